// "Review": the job's recording in Rerun's web viewer, with the same blueprint as `rig review`.
// The .rrd is fetched with the bearer header and handed to the viewer through a channel (the viewer's
// own ?url= would fetch it without the header, and the token must never go into a URL).

import { ApiError, authHeaders } from "./api.js";
import { startPage, status } from "./layout.js";

const params = new URLSearchParams(location.search);
const jobId = params.get("id");
const name = params.get("name");

async function recording() {
  const path = `/api/jobs/${encodeURIComponent(jobId)}/review/${encodeURIComponent(name)}`;
  const response = await fetch(path, { headers: authHeaders() });
  if (!response.ok) {
    let detail = response.statusText;
    try { detail = (await response.json()).detail || detail; } catch { /* not JSON */ }
    throw new ApiError(response.status, detail);
  }
  return new Uint8Array(await response.arrayBuffer());
}

startPage("jobs", async () => {
  if (!jobId || !name) return status("the address needs ?id=JOB&name=ARTIFACT.mcap", "error");
  document.title = `Review job ${jobId} — HIL rig`;
  try {
    const [bytes] = await Promise.all([recording(), wasm_bindgen({ module_or_path: "/viewer/re_viewer_bg.wasm" })]);
    const handle = new wasm_bindgen.WebHandle({
      url: [], manifest_url: null, render_backend: params.get("renderer"), video_decoder: null,
      hide_welcome_screen: true, enable_history: false, notebook: false, persist: false, fallback_token: null,
      theme: null,
    });
    await handle.start(document.getElementById("viewer-canvas"));
    const channel = `job-${jobId}`;
    handle.open_channel(channel, `job ${jobId}: ${name}`);
    handle.send_rrd_to_channel(channel, bytes);
    handle.close_channel(channel);
    window.rigViewer = { handle, bytes: bytes.length };
    document.body.dataset.viewer = "loaded";
    status(`job ${jobId}: ${name} (${(bytes.length / 1024).toFixed(0)} KiB recording)`);
    document.getElementById("status").classList.add("visually-hidden");   // the viewer's own bar is there
    setInterval(() => {
      if (handle.has_panicked()) status(`the viewer crashed: ${handle.panic_message()}`, "error");
    }, 2000);
  } catch (error) {
    document.body.dataset.viewer = "failed";
    status(`review: ${error.message || error}`, "error");
  }
});
