// The service's HTTP API as the pages use it: the token lives in this tab's sessionStorage and goes out
// as the bearer header only (never in a URL, so it stays out of history, logs and Referer headers).

const TOKEN_KEY = "rig.token";

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

export class ApiError extends Error {
  constructor(status, detail) {
    super(`${status}: ${detail}`);
    this.status = status;
    this.detail = detail;
  }
}

export function authHeaders(extra = {}) {
  const headers = { ...extra };
  const t = token();
  if (t) headers.Authorization = `Bearer ${t}`;
  return headers;
}

// FastAPI answers {"detail": "..."} or {"detail": [{"loc": [...], "msg": ...}]} (422): one line either way.
function detailText(body, fallback) {
  const detail = body && body.detail;
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => `${(d.loc || []).filter((p) => p !== "body").join(".")}: ${d.msg}`).join("; ");
  }
  return fallback;
}

// A request that gets no answer within this long fails (a poll stuck on a lost connection would stop the
// page's polling with it); a caller's own signal replaces it.
const REQUEST_TIMEOUT_MS = 20000;

export async function request(path, { method = "GET", body, signal } = {}) {
  const headers = authHeaders({ Accept: "application/json" });
  const init = { method, headers, signal: signal || AbortSignal.timeout(REQUEST_TIMEOUT_MS) };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const text = await response.text();
  let parsed = null;
  try {
    parsed = text ? JSON.parse(text) : null;
  } catch {
    parsed = null;
  }
  if (!response.ok) {
    const error = new ApiError(response.status, detailText(parsed, text.slice(0, 200) || response.statusText));
    if (response.status === 401) document.dispatchEvent(new CustomEvent("rig:unauthorized", { detail: error }));
    throw error;
  }
  return parsed;
}

export const get = (path, options) => request(path, options);
export const post = (path, body, options = {}) => request(path, { ...options, method: "POST", body: body ?? {} });
export const del = (path, options = {}) => request(path, { ...options, method: "DELETE" });

// A binary or text artifact, fetched with the bearer header (an <a href> could not send it).
export async function fetchBlob(path, { signal } = {}) {
  const response = await fetch(path, { headers: authHeaders(), signal });
  if (!response.ok) throw new ApiError(response.status, response.statusText);
  return response.blob();
}

export function query(params) {
  const search = new URLSearchParams();
  for (const [key, value] of Object.entries(params)) {
    if (value !== undefined && value !== null && value !== "") search.set(key, value);
  }
  const text = search.toString();
  return text ? `?${text}` : "";
}
