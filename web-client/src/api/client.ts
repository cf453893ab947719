// The one module that talks to the server. Same origin, base /api/v1.
// A 401 asks the user for a token (kept in localStorage) and retries once.
import type { Problem } from './types';
import { parseProblem } from '../lib/problem';
import { createSseParser, type SseEvent } from '../lib/sse';

export const API_BASE = '/api/v1';
const TOKEN_KEY = 'trackerr.token';

export class ApiError extends Error {
  constructor(public readonly problem: Problem) {
    super(problem.detail ? `${problem.title}: ${problem.detail}` : problem.title);
  }
  get status(): number {
    return this.problem.status;
  }
}

// localStorage, or memory where there is none (tests, locked-down browsers).
let memoryToken: string | null = null;
export function getToken(): string | null {
  try {
    return localStorage.getItem(TOKEN_KEY);
  } catch {
    return memoryToken;
  }
}

export function setToken(token: string | null): void {
  memoryToken = token;
  try {
    if (token) localStorage.setItem(TOKEN_KEY, token);
    else localStorage.removeItem(TOKEN_KEY);
  } catch {
    /* memory only */
  }
}

/** Called on a 401; resolves to a new token, or null when the user gives up. */
let askToken: (reason: string) => Promise<string | null> = async () => null;
export function onUnauthorized(handler: (reason: string) => Promise<string | null>): void {
  askToken = handler;
}

function authHeaders(): Record<string, string> {
  const t = getToken();
  return t ? { Authorization: `Bearer ${t}` } : {};
}

async function send(method: string, path: string, body?: unknown, headers: Record<string, string> = {}): Promise<Response> {
  const init: RequestInit = { method, headers: { Accept: 'application/json', ...headers, ...authHeaders() } };
  if (body !== undefined) {
    init.body = JSON.stringify(body);
    (init.headers as Record<string, string>)['Content-Type'] = 'application/json';
  }
  try {
    return await fetch(API_BASE + path, init);
  } catch (e) {
    throw new ApiError({ type: 'about:blank', title: 'Network error', status: 0, detail: String(e) });
  }
}

async function toProblem(res: Response): Promise<ApiError> {
  return new ApiError(parseProblem(res.status, res.headers.get('Content-Type'), await res.text()));
}

/** Runs a request, asking for a token and retrying once on 401. */
async function withAuth(run: () => Promise<Response>): Promise<Response> {
  let res = await run();
  if (res.status === 401) {
    const problem = await toProblem(res);
    const token = await askToken(problem.message);
    if (!token) throw problem;
    setToken(token);
    res = await run();
  }
  return res;
}

export interface JsonResponse<T> {
  body: T;
  status: number;
  headers: Headers;
}

export async function request<T>(method: string, path: string, body?: unknown, headers?: Record<string, string>): Promise<JsonResponse<T>> {
  const res = await withAuth(() => send(method, path, body, headers));
  if (!res.ok && res.status !== 304) throw await toProblem(res);
  const text = res.status === 204 || res.status === 304 ? '' : await res.text();
  return { body: (text ? JSON.parse(text) : null) as T, status: res.status, headers: res.headers };
}

/** A list answer: a bare array, or an object holding one (`{"jobs": [...]}`, `{"items": [...]}`). */
export function asList<T>(v: unknown): T[] {
  if (Array.isArray(v)) return v as T[];
  if (v && typeof v === 'object') {
    const arr = Object.values(v).find(Array.isArray);
    if (arr) return arr as T[];
  }
  return [];
}

export const api = {
  get: async <T>(path: string) => (await request<T>('GET', path)).body,
  post: async <T>(path: string, body?: unknown) => (await request<T>('POST', path, body ?? {})).body,
  put: async <T>(path: string, body?: unknown) => (await request<T>('PUT', path, body ?? {})).body,
  /** GET of a list; `orEmpty` answers [] on 404 (a route or parent not there yet). */
  list: async <T>(path: string, orEmpty = false): Promise<T[]> => asList<T>(orEmpty ? await api.getOrNull<unknown>(path) : await api.get<unknown>(path)),
  /** GET that answers null on 404 (an endpoint or object that is not there yet). */
  getOrNull: async <T>(path: string): Promise<T | null> => {
    try {
      return (await request<T>('GET', path)).body;
    } catch (e) {
      if (e instanceof ApiError && (e.status === 404 || e.status === 405 || e.status === 501)) return null;
      throw e;
    }
  },
};

/**
 * Uploads a body with XMLHttpRequest so that upload progress can be shown.
 * `onProgress` gets 0..1 (or NaN when the size is unknown).
 */
export function upload<T>(
  path: string,
  body: Blob,
  contentType: string,
  onProgress: (fraction: number) => void,
): { promise: Promise<T>; abort: () => void } {
  let xhr: XMLHttpRequest | null = null;
  const once = () =>
    new Promise<{ status: number; contentType: string | null; text: string }>((resolve, reject) => {
      xhr = new XMLHttpRequest();
      xhr.open('POST', API_BASE + path);
      xhr.setRequestHeader('Content-Type', contentType);
      xhr.setRequestHeader('Accept', 'application/json');
      for (const [k, v] of Object.entries(authHeaders())) xhr.setRequestHeader(k, v);
      xhr.upload.onprogress = (e) => onProgress(e.lengthComputable ? e.loaded / e.total : NaN);
      xhr.onload = () => resolve({ status: xhr!.status, contentType: xhr!.getResponseHeader('Content-Type'), text: xhr!.responseText });
      xhr.onerror = () => reject(new ApiError({ type: 'about:blank', title: 'Network error', status: 0, detail: 'the upload failed' }));
      xhr.onabort = () => reject(new ApiError({ type: 'about:blank', title: 'Cancelled', status: 0, detail: 'upload cancelled' }));
      xhr.send(body);
    });
  const promise = (async () => {
    let r = await once();
    if (r.status === 401) {
      const p = parseProblem(r.status, r.contentType, r.text);
      const token = await askToken(p.detail || p.title);
      if (!token) throw new ApiError(p);
      setToken(token);
      r = await once();
    }
    if (r.status < 200 || r.status >= 300) throw new ApiError(parseProblem(r.status, r.contentType, r.text));
    onProgress(1);
    return JSON.parse(r.text) as T;
  })();
  return { promise, abort: () => (xhr as XMLHttpRequest | null)?.abort() };
}

/**
 * Reads a server-sent-event stream (with the Authorization header, which
 * EventSource cannot send). Resolves when the stream ends; rejects with an
 * ApiError when the server refuses it (e.g. 404: no events endpoint).
 */
export async function streamEvents(path: string, onEvent: (e: SseEvent) => void, signal?: AbortSignal): Promise<void> {
  const res = await withAuth(() => fetch(API_BASE + path, { headers: { Accept: 'text/event-stream', ...authHeaders() }, signal }));
  if (!res.ok || !res.body) throw await toProblem(res);
  const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
  const push = createSseParser(onEvent);
  try {
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      push(value);
    }
    push('\n\n');
  } finally {
    reader.releaseLock();
  }
}

/** Offers a JSON value as a file download. */
export function downloadJson(name: string, value: unknown): void {
  const blob = new Blob([JSON.stringify(value, null, 2) + '\n'], { type: 'application/json' });
  const a = document.createElement('a');
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}
