// A server-sent-events parser (the WHATWG event-stream format) and the
// reading of job progress out of its events. We read the stream through
// fetch rather than EventSource so that the Authorization header can be sent.
import type { Job, JobStatus } from '../api/types';
import { FINAL_STATUSES } from '../api/types';

export interface SseEvent {
  event: string;
  data: string;
  id?: string;
}

/** Returns a function to feed text chunks; complete events go to `onEvent`. */
export function createSseParser(onEvent: (e: SseEvent) => void): (chunk: string) => void {
  let buffer = '';
  let data: string[] = [];
  let event = '';
  let id: string | undefined;
  let sawCr = false;
  const dispatch = () => {
    if (data.length) onEvent({ event: event || 'message', data: data.join('\n'), ...(id !== undefined ? { id } : {}) });
    data = [];
    event = '';
  };
  const line = (l: string) => {
    if (l === '') return dispatch();
    if (l.startsWith(':')) return;
    const colon = l.indexOf(':');
    const name = colon < 0 ? l : l.slice(0, colon);
    let value = colon < 0 ? '' : l.slice(colon + 1);
    if (value.startsWith(' ')) value = value.slice(1);
    if (name === 'data') data.push(value);
    else if (name === 'event') event = value;
    else if (name === 'id') id = value;
  };
  return (chunk: string) => {
    if (sawCr && chunk.startsWith('\n')) chunk = chunk.slice(1); // a CRLF split across chunks
    sawCr = false;
    buffer += chunk;
    let m: RegExpExecArray | null;
    const re = /\r\n|\r|\n/g;
    let start = 0;
    while ((m = re.exec(buffer))) {
      if (m[0] === '\r' && m.index === buffer.length - 1) {
        sawCr = true;
      }
      line(buffer.slice(start, m.index));
      start = m.index + m[0].length;
    }
    buffer = buffer.slice(start);
  };
}

export interface JobUpdate {
  progress?: number;
  stage?: string;
  status?: JobStatus;
  /** Present when the event carries a whole job. */
  job?: Partial<Job>;
  error?: { title: string; detail: string } | null;
}

const STATUSES: readonly string[] = ['queued', 'running', 'succeeded', 'failed', 'cancelled'];

/**
 * Reads a job update out of one event. Accepts the shapes a server may
 * reasonably send: a whole job (`{"id", "status", "progress", ...}`),
 * `{"progress": 0.4, "stage": "..."}`, `{"status": "succeeded"}`, a bare
 * number as data, or an event named after the status with the job as data.
 * Progress above 1 is read as a percentage. Returns null for anything else.
 */
export function jobUpdateFromEvent(e: SseEvent): JobUpdate | null {
  const update: JobUpdate = {};
  if (STATUSES.includes(e.event)) update.status = e.event as JobStatus;
  const text = e.data.trim();
  let value: unknown = text;
  try {
    value = JSON.parse(text);
  } catch {
    /* plain text */
  }
  if (typeof value === 'number') {
    update.progress = normProgress(value);
  } else if (typeof value === 'string') {
    if (STATUSES.includes(value)) update.status = value as JobStatus;
    else if (value && e.event === 'stage') update.stage = value;
  } else if (value && typeof value === 'object') {
    const o = value as Record<string, unknown>;
    if (typeof o.progress === 'number') update.progress = normProgress(o.progress);
    if (typeof o.stage === 'string') update.stage = o.stage;
    if (typeof o.status === 'string' && STATUSES.includes(o.status)) update.status = o.status as JobStatus;
    if (o.error && typeof o.error === 'object') update.error = o.error as JobUpdate['error'];
    if (typeof o.id === 'number' && typeof o.status === 'string') update.job = o as Partial<Job>;
  }
  if (update.status && FINAL_STATUSES.includes(update.status) && update.status === 'succeeded') update.progress ??= 1;
  return Object.keys(update).length ? update : null;
}

function normProgress(p: number): number {
  if (!Number.isFinite(p)) return 0;
  const v = p > 1 ? p / 100 : p;
  return Math.min(1, Math.max(0, v));
}

export function isFinal(status: string | undefined): boolean {
  return !!status && (FINAL_STATUSES as readonly string[]).includes(status);
}
