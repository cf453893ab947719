// Session upload formats (docs/api.md, Sessions; docs/openapi.json): which
// format a file is, which Content-Type goes with it, which query parameters
// each format takes, and the upload URL. Also the `.rom` tool upload URL.

export const FORMATS = ['json', 'csv-long', 'csv-wide', 'csv-poses', 'c3d', 'n3d', 'ndi-csv', 'plus', 'optitrack', 'vicon'] as const;
export type Format = (typeof FORMATS)[number];

export const FORMAT_LABELS: Record<Format, string> = {
  json: 'JSON (markers or poses)',
  'csv-long': 'CSV long (frame,time,marker,x,y,z)',
  'csv-wide': 'CSV wide (frame,time,<id>_x,...)',
  'csv-poses': 'CSV poses (frame,time,m00..m33)',
  c3d: 'C3D',
  n3d: 'NDI n3d',
  'ndi-csv': 'NDI CSV export (#Tools…)',
  plus: 'PLUS sequence (.mha, .mhd, .nrrd)',
  optitrack: 'OptiTrack Motive CSV',
  vicon: 'Vicon Nexus CSV',
};

/** The file name endings the upload's file picker offers. */
export const UPLOAD_ACCEPT = '.json,.csv,.txt,.c3d,.n3d,.mha,.mhd,.nrrd';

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
    case 'ndi-csv':
    case 'optitrack':
    case 'vicon':
      return 'text/csv';
    case 'c3d':
    case 'n3d':
    case 'plus':
      return 'application/octet-stream';
  }
}

// ---- per-format query parameters ----

/** The optional query parameters of an upload, by the server's names (which its field errors use too). */
export const UPLOAD_PARAMS = ['columns', 'ndi_tool', 'transform', 'relative_to', 'frame_rate_hz'] as const;
export type UploadParam = (typeof UPLOAD_PARAMS)[number];

/**
 * Which parameters each format takes. The server answers 422 to a parameter
 * sent with a format it does not apply to, so only these are sent.
 */
export const FORMAT_PARAMS: Record<Format, readonly UploadParam[]> = {
  json: ['frame_rate_hz'],
  'csv-long': ['frame_rate_hz'],
  'csv-wide': ['frame_rate_hz'],
  'csv-poses': ['frame_rate_hz'],
  c3d: ['frame_rate_hz'],
  n3d: ['columns', 'frame_rate_hz'],
  'ndi-csv': ['columns', 'ndi_tool', 'frame_rate_hz'],
  plus: ['transform', 'relative_to', 'frame_rate_hz'],
  optitrack: ['frame_rate_hz'],
  vicon: ['frame_rate_hz'],
};

/** Parameters the server needs for a format (without them it answers 422, listing the choices the file offers). */
export const REQUIRED_PARAMS: Partial<Record<Format, readonly UploadParam[]>> = {
  plus: ['transform'],
};

export function takesParam(format: Format, param: UploadParam): boolean {
  return FORMAT_PARAMS[format].includes(param);
}

export interface ParamInfo {
  label: string;
  placeholder?: string;
  /** The hint under the input; a function when it depends on the format. */
  hint: (format: Format) => string;
}

export const PARAM_INFO: Record<UploadParam, ParamInfo> = {
  columns: {
    label: 'Marker columns',
    placeholder: '1,2,3,4,5,6',
    hint: () => "The file's marker numbers (1-based, comma separated) of the tool's markers, in tool order. Default: file marker k is tool marker k.",
  },
  ndi_tool: {
    label: 'NDI tool',
    placeholder: 'e.g. Port 1',
    hint: () => 'Which tool of a multi-tool file; the server lists the tools it finds when this is missing or wrong.',
  },
  transform: {
    label: 'Transform',
    placeholder: 'StylusToTracker',
    hint: () => 'Required: the transform to import, e.g. StylusToTracker. The server lists the names it finds when this is missing or wrong.',
  },
  relative_to: {
    label: 'Relative to',
    placeholder: 'Reference',
    hint: () => 'Optional: take the transform relative to this tool, e.g. Reference gives inv(ReferenceToTracker) · StylusToTracker.',
  },
  frame_rate_hz: {
    label: 'Frame rate (Hz)',
    placeholder: 'from the file',
    hint: (f) =>
      f === 'ndi-csv'
        ? 'The rate of the frame counter, which gives the times (60 Hz by default).'
        : 'Overrides the rate the file states; needed only when the file has no time stamps.',
  },
};

/** The values of the per-format parameters; empty ones are not sent. */
export type UploadOptions = Partial<Record<UploadParam, string | number | null | undefined>>;

/** `1, 2 ,3` → `1,2,3`. */
function normaliseColumns(v: string): string {
  return v
    .split(',')
    .map((c) => c.trim())
    .join(',');
}

/** The parameters of `options` that `format` takes, trimmed, empty ones dropped. */
export function uploadQuery(format: Format, options: UploadOptions = {}): [UploadParam, string][] {
  const out: [UploadParam, string][] = [];
  for (const p of FORMAT_PARAMS[format]) {
    const raw = options[p];
    if (raw == null) continue;
    if (typeof raw === 'number' && !Number.isFinite(raw)) continue;
    let v = String(raw).trim();
    if (p === 'columns') v = normaliseColumns(v);
    if (v) out.push([p, v]);
  }
  return out;
}

/**
 * Field errors found before sending (the server checks the same and more):
 * marker numbers, a positive frame rate, lengths. Only the parameters
 * `format` takes are checked. A missing required parameter is left to the
 * server, whose 422 lists the choices the file offers.
 */
export function checkUploadOptions(format: Format, options: UploadOptions = {}): { field: UploadParam; message: string }[] {
  const errors: { field: UploadParam; message: string }[] = [];
  const given = new Map(uploadQuery(format, options));
  const columns = given.get('columns');
  if (columns != null && !/^[1-9][0-9]*(,[1-9][0-9]*)*$/.test(columns))
    errors.push({ field: 'columns', message: 'marker numbers 1, 2, … separated by commas, e.g. 1,2,3,4' });
  const rate = given.get('frame_rate_hz');
  if (rate != null) {
    const r = Number(rate);
    if (!Number.isFinite(r) || r <= 0) errors.push({ field: 'frame_rate_hz', message: 'a positive number of frames per second' });
  }
  for (const p of ['ndi_tool', 'transform', 'relative_to'] as const) {
    const v = given.get(p);
    if (v != null && v.length > 256) errors.push({ field: p, message: 'at most 256 characters' });
  }
  return errors;
}

/** The upload URL (relative to the API base), with only the parameters `format` takes. */
export function uploadPath(tracker: string, tool: string, format: Format, options: UploadOptions = {}): string {
  const q = new URLSearchParams({ tool, format });
  for (const [k, v] of uploadQuery(format, options)) q.set(k, v);
  return `/trackers/${encodeURIComponent(tracker)}/sessions?${q}`;
}

// ---- guessing ----

/** The vendor CSV export a first line names: NDI `#Tools`, OptiTrack `Format Version`, Vicon `Trajectories`/`Devices`. */
export function csvVendor(firstLine: string): Format | null {
  const line = firstLine.replace(/^\uFEFF/, '').replace(/^"+/, '').toLowerCase();
  if (line.startsWith('#tools')) return 'ndi-csv';
  if (line.startsWith('format version')) return 'optitrack';
  if (line.startsWith('trajectories') || line.startsWith('devices')) return 'vicon';
  return null;
}

/**
 * Guesses the format of a file from its name and its first bytes (for CSV,
 * the first line). Returns null when it cannot tell (the user picks).
 */
export function guessFormat(fileName: string, head = ''): Format | null {
  const name = fileName.toLowerCase();
  if (name.endsWith('.json')) return 'json';
  if (name.endsWith('.c3d')) return 'c3d';
  if (name.endsWith('.n3d')) return 'n3d';
  if (name.endsWith('.mha') || name.endsWith('.mhd') || name.endsWith('.nrrd')) return 'plus';
  const text = head.replace(/^\uFEFF/, '');
  const firstLine = text.split(/\r?\n/, 1)[0] ?? '';
  const vendor = csvVendor(firstLine);
  if (vendor) return vendor;
  const cols = firstLine.split(',').map((c) => c.trim().toLowerCase());
  if (name.endsWith('.csv') || name.endsWith('.txt') || cols.length > 3) {
    if (cols.includes('marker')) return 'csv-long';
    if (cols.includes('m00') && cols.includes('m33')) return 'csv-poses';
    if (cols.some((c) => c.endsWith('_x'))) return 'csv-wide';
  }
  if (text.trimStart().startsWith('{')) return 'json';
  // PLUS sequence files without their usual ending: a NRRD magic or a MetaImage header.
  if (/^NRRD\d{4}/.test(text) || /^ObjectType\s*=\s*Image\b/i.test(text)) return 'plus';
  return null;
}

// ---- tools from NDI .rom files ----

export const TOOL_NAME = /^[A-Za-z0-9._-]{1,64}$/;

/**
 * The default tool name of a `.rom` file: its stem (the name without the last
 * extension), each character outside `[A-Za-z0-9._-]` replaced by `-`, at most
 * 64 characters; `rom` when nothing is left (as `trackerr pivot --tool X.rom`).
 */
export function romToolName(fileName: string): string {
  const base = fileName.split(/[/\\]/).pop() ?? '';
  const dot = base.lastIndexOf('.');
  const stem = dot > 0 ? base.slice(0, dot) : base;
  const name = Array.from(stem, (c) => (/^[A-Za-z0-9._-]$/.test(c) ? c : '-'))
    .slice(0, 64)
    .join('');
  return name || 'rom';
}

/** The URL (relative to the API base) that creates a tool from a `.rom` body. */
export function romToolPath(name: string): string {
  return `/tools?${new URLSearchParams({ format: 'rom', name })}`;
}

/** The Content-Type of a `.rom` body. */
export const ROM_CONTENT_TYPE = 'application/octet-stream';
