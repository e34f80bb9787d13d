// A job's live stream (GET /api/jobs/{id}/live): `state`, `event` and `cycles` events, read with fetch()
// so the bearer header goes along; reconnects after a dropped connection until the job has ended.

import { authHeaders } from "./api.js";
import { readEventStream } from "./sse.js";

const ENDED = new Set(["succeeded", "failed", "cancelled", "interrupted", "error", "passed", "tripped", "done"]);

export function jobEnded(state) {
  return ENDED.has(String(state || "").toLowerCase());
}

function parse(data) {
  try {
    return JSON.parse(data);
  } catch {
    return data;
  }
}

export function followJob(jobId, { onState, onEvent, onCycles, onClose }) {
  const controller = new AbortController();
  let ended = false;
  const dispatch = ({ type, data }) => {
    const payload = parse(data);
    if (type === "state") {
      const state = payload && typeof payload === "object" ? payload.state : payload;
      if (jobEnded(state)) ended = true;
      onState?.(payload);
    } else if (type === "event") onEvent?.(payload);
    else if (type === "cycles") onCycles?.(payload);
  };
  (async () => {
    let delayMs = 500;
    while (!controller.signal.aborted && !ended) {
      try {
        const code = await readEventStream(`/api/jobs/${encodeURIComponent(jobId)}/live`, {
          headers: authHeaders(), signal: controller.signal, onEvent: dispatch, onOpen: () => { delayMs = 500; },
        });
        if (code === 401 || code === 403 || code === 404) break;
      } catch (error) {
        if (controller.signal.aborted) break;
      }
      if (ended) break;
      await new Promise((resolve) => setTimeout(resolve, delayMs));
      delayMs = Math.min(delayMs * 2, 5000);
    }
    onClose?.();
  })();
  return () => controller.abort();
}
