// Session upload formats (docs/api.md, Sessions): which format a file is, which
// Content-Type goes with it, and the upload URL.

export const FORMATS = ['json', 'csv-long', 'csv-wide', 'csv-poses', 'c3d', 'n3d'] as const;
export type Format = (typeof FORMATS)[number];

export const FORMAT_LABELS: Record<Format, string> = {
  json: 'JSON (markers or poses)',
  'csv-long': 'CSV long (frame,time,marker,x,y,z)',
  'csv-wide': 'CSV wide (frame,time,<id>_x,...)',
  'csv-poses': 'CSV poses (frame,time,m00..m33)',
  c3d: 'C3D',
  n3d: 'NDI n3d',
};

export function isFormat(s: string): s is Format {
  return (FORMATS as readonly string[]).includes(s);
}

/** The Content-Type to send a body of `format` with. */
export function contentTypeFor(format: Format): string {
  switch (format) {
    case 'json':
      return 'application/json';
    case 'csv-long':
    case 'csv-wide':
    case 'csv-poses':
      return 'text/csv';
    case 'c3d':
    case 'n3d':
      return 'application/octet-stream';
  }
}

/**
 * Guesses the format of a file from its name and, for CSV, its header line.
 * Returns null when it cannot tell (the user picks).
 */
export function guessFormat(fileName: string, head = ''): Format | null {
  const name = fileName.toLowerCase();
  if (name.endsWith('.json')) return 'json';
  if (name.endsWith('.c3d')) return 'c3d';
  if (name.endsWith('.n3d')) return 'n3d';
  const firstLine = head.replace(/^\uFEFF/, '').split(/\r?\n/, 1)[0] ?? '';
  const cols = firstLine.split(',').map((c) => c.trim().toLowerCase());
  if (name.endsWith('.csv') || name.endsWith('.txt') || cols.length > 3) {
    if (cols.includes('marker')) return 'csv-long';
    if (cols.includes('m00') && cols.includes('m33')) return 'csv-poses';
    if (cols.some((c) => c.endsWith('_x'))) return 'csv-wide';
  }
  if (head.trimStart().startsWith('{')) return 'json';
  return null;
}

/** The upload URL (relative to the API base). */
export function uploadPath(tracker: string, tool: string, format: Format, frameRateHz?: number | null): string {
  const q = new URLSearchParams({ tool, format });
  if (frameRateHz != null && Number.isFinite(frameRateHz) && frameRateHz > 0) q.set('frame_rate_hz', String(frameRateHz));
  return `/trackers/${encodeURIComponent(tracker)}/sessions?${q}`;
}
