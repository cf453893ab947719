// problem+json (RFC 9457) parsing and the mapping of `errors[].field` onto the
// fields of a form.
import type { Problem } from '../api/types';

/** Parses an error answer into a Problem, whatever the server sent. */
export function parseProblem(status: number, contentType: string | null, body: string): Problem {
  const fallback: Problem = {
    type: 'about:blank',
    title: statusTitle(status),
    status,
    detail: body.trim().slice(0, 500),
  };
  const ct = (contentType ?? '').toLowerCase();
  if (!ct.includes('json') && !body.trimStart().startsWith('{')) return fallback;
  try {
    const v = JSON.parse(body) as Partial<Problem> | null;
    if (!v || typeof v !== 'object') return fallback;
    const errors = Array.isArray(v.errors)
      ? v.errors
          .filter((e) => e && typeof e === 'object')
          .map((e) => ({ field: String(e.field ?? ''), message: String(e.message ?? '') }))
      : undefined;
    return {
      type: typeof v.type === 'string' ? v.type : 'about:blank',
      title: typeof v.title === 'string' ? v.title : statusTitle(status),
      status: typeof v.status === 'number' ? v.status : status,
      detail: typeof v.detail === 'string' ? v.detail : '',
      ...(errors && errors.length ? { errors } : {}),
    };
  } catch {
    return fallback;
  }
}

function statusTitle(status: number): string {
  const titles: Record<number, string> = {
    0: 'Network error',
    400: 'Bad Request',
    401: 'Unauthorized',
    403: 'Forbidden',
    404: 'Not Found',
    409: 'Conflict',
    413: 'Payload Too Large',
    415: 'Unsupported Media Type',
    422: 'Unprocessable Content',
    500: 'Internal Server Error',
    503: 'Service Unavailable',
  };
  return titles[status] ?? `HTTP ${status}`;
}

export interface FieldErrorMap {
  /** Messages per form field (a key of the form). */
  byField: Record<string, string[]>;
  /** Messages that belong to no form field, shown at the top of the form. */
  general: string[];
}

/**
 * Maps a problem's `errors[].field` paths onto form fields.
 *
 * A path matches a form field by its root (`markers[2].normal` → `markers`,
 * `params.session` → `session` when `params` is not itself a field), or
 * through `aliases` (e.g. `{ body: 'file', frames: 'file' }` for an upload,
 * where everything about the body belongs to the file input). The problem's
 * `detail` goes to `general` when no field error explains it. With
 * `fallback`, errors that match no field go to that field instead of
 * `general`, prefixed with their path (an upload's row and column problems
 * belong at the file input).
 */
export function mapFieldErrors(
  problem: Problem,
  fields: readonly string[],
  aliases: Record<string, string> = {},
  fallback?: string,
): FieldErrorMap {
  const byField: Record<string, string[]> = {};
  const general: string[] = [];
  const known = new Set(fields);
  for (const e of problem.errors ?? []) {
    const target = resolveField(e.field, known, aliases);
    const message = e.message || problem.detail || problem.title;
    const labelled = e.field ? `${e.field}: ${message}` : message;
    if (target) (byField[target] ??= []).push(target === e.field ? message : labelled);
    else if (fallback) (byField[fallback] ??= []).push(labelled);
    else general.push(labelled);
  }
  if (Object.keys(byField).length === 0 && general.length === 0) {
    general.push(problem.detail ? `${problem.title}: ${problem.detail}` : problem.title);
  }
  return { byField, general };
}

function resolveField(path: string, known: Set<string>, aliases: Record<string, string>): string | null {
  if (!path) return null;
  if (known.has(path)) return path;
  if (aliases[path]) return aliases[path];
  const segments = path.split(/[.[\]/]+/).filter(Boolean);
  // Try the root first, then each deeper segment (`params.session` → `session`).
  for (let i = 0; i < segments.length; i++) {
    const s = segments[i];
    if (known.has(s)) return s;
    if (aliases[s]) return aliases[s];
    const prefix = segments.slice(0, i + 1).join('.');
    if (known.has(prefix)) return prefix;
  }
  return null;
}
