// Server-sent events over fetch(): EventSource cannot send an Authorization header, so the stream is read
// from the response body and parsed here (the WHATWG event-stream format: "event:", "data:", "id:",
// "retry:" lines, a blank line dispatches, lines starting with ":" are comments).

export class EventStreamParser {
  constructor(onEvent) {
    this.onEvent = onEvent;
    this.buffer = "";
    this.reset();
    this.lastEventId = "";
    this.retryMs = null;
  }

  reset() {
    this.type = "";
    this.data = [];
  }

  // Feed decoded text in chunks of any size; complete events are dispatched as they end.
  push(text) {
    this.buffer += text;
    let start = 0;
    for (;;) {
      const match = /\r\n|\r|\n/.exec(this.buffer.slice(start));
      if (!match) break;
      const end = start + match.index;
      // a lone "\r" at the end of a chunk may be the first half of "\r\n": wait for the next chunk
      if (match[0] === "\r" && end + 1 === this.buffer.length) break;
      this.line(this.buffer.slice(start, end));
      start = end + match[0].length;
    }
    this.buffer = this.buffer.slice(start);
  }

  line(line) {
    if (line === "") {
      if (this.data.length) {
        this.onEvent({ type: this.type || "message", data: this.data.join("\n"), id: this.lastEventId });
      }
      this.reset();
      return;
    }
    if (line.startsWith(":")) return;
    const colon = line.indexOf(":");
    const field = colon < 0 ? line : line.slice(0, colon);
    let value = colon < 0 ? "" : line.slice(colon + 1);
    if (value.startsWith(" ")) value = value.slice(1);
    if (field === "event") this.type = value;
    else if (field === "data") this.data.push(value);
    else if (field === "id" && !value.includes("\0")) this.lastEventId = value;
    else if (field === "retry" && /^\d+$/.test(value)) this.retryMs = Number(value);
  }
}

// Follow an event stream with the given headers until `signal` aborts or the server ends it.
// onEvent({type, data, id}); resolves with the HTTP status of the last response (204 or an error ends it).
export async function readEventStream(url, { headers = {}, signal, onEvent, onOpen }) {
  const response = await fetch(url, { headers: { ...headers, Accept: "text/event-stream" }, signal, cache: "no-store" });
  if (!response.ok || !response.body) return response.status;
  if (onOpen) onOpen(response);
  const parser = new EventStreamParser(onEvent);
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  try {
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      parser.push(value);
    }
  } finally {
    reader.releaseLock();
  }
  return response.status;
}
