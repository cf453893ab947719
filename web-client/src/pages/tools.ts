// Tools (rigid bodies): canonical and uploaded; a 3-D plot of markers and normals.
import type { Tool } from '../api/types';
import { api, ApiError, upload } from '../api/client';
import type { Route } from '../router';
import { go, href, rerender } from '../router';
import { ROM_CONTENT_TYPE, romToolName, romToolPath, TOOL_NAME } from '../lib/formats';
import { toolFigure } from '../lib/plots';
import { add, clearFormErrors, empty, errorBox, field, fmt, h, plot, progressBar, showFormError, table } from '../ui/dom';

/** The canonical bodies of reference/bodies/ (a fresh database holds them, read-only). */
export const CANONICAL_TOOLS = ['standard-pointer', 'composite', 'collar-flat', 'collar-bumpy'];

export const isCanonical = (t: Tool) => t.builtin ?? CANONICAL_TOOLS.includes(t.name);

export async function renderTools(root: HTMLElement, route: Route): Promise<void> {
  const tools = await api.list<Tool>('/tools');
  const selected = route.args[0] ?? tools.find((t) => t.name === 'composite')?.name ?? tools[0]?.name;
  add(root, h('h2', {}, 'Tools'));
  const list = tools.length
    ? table(
        ['name', 'kind', 'markers', 'faulty', 'normals', 'tip', 'targets'],
        tools.map((t) => [
          h('a', { href: href('tools', [t.name]), 'data-testid': `tool-${t.name}`, class: t.name === selected ? 'current' : '' }, t.name),
          isCanonical(t) ? h('span', { class: 'badge' }, 'canonical') : t.ndi ? 'uploaded (.rom)' : 'uploaded',
          String(t.markers?.length ?? 0),
          String(t.faulty_markers?.length ?? 0),
          t.markers?.every((m) => m.normal) ? 'yes' : 'no',
          t.tip ? fmt(t.tip) : '—',
          Object.keys(t.targets ?? {}).join(', ') || '—',
        ]),
        { 'data-testid': 'tool-list' },
      )
    : empty('No tools.');
  const detail = h('section', { class: 'card grow', 'data-testid': 'tool-detail' });
  add(root, h('div', { class: 'columns' }, h('section', { class: 'card' }, list, uploadForm(), romForm()), detail));
  const tool = tools.find((t) => t.name === selected) ?? (selected ? await api.getOrNull<Tool>(`/tools/${encodeURIComponent(selected)}`) : null);
  if (!tool) {
    add(detail, selected ? errorBox(`No tool named ${selected}.`) : empty('Select a tool.'));
    return;
  }
  add(
    detail,
    h('h3', {}, tool.name, isCanonical(tool) ? h('span', { class: 'badge' }, 'canonical') : null),
    tool.description ? h('p', { class: 'hint' }, tool.description) : null,
    toolMeta(tool),
    plot(toolFigure(tool), 'plot-tool', 520),
    h(
      'details',
      {},
      h('summary', {}, `Markers (${tool.markers.length})`),
      table(
        ['id', 'position (mm)', 'normal'],
        [
          ...tool.markers.map((m) => [m.id, fmt(m.position), m.normal ? fmt(m.normal) : '—']),
          ...(tool.faulty_markers ?? []).map((m) => [`${m.id} (faulty)`, fmt(m.position), m.normal ? fmt(m.normal) : '—']),
        ],
      ),
    ),
  );
}

function uploadForm(): HTMLElement {
  const text = h('textarea', { rows: 10, spellcheck: 'false', class: 'code', 'data-testid': 'tool-json', placeholder: '{"name": "my-pointer", "markers": [{"id": "A", "position": [0, 0, 0], "normal": [0, 0, 1]}, ...]}' });
  const file = h('input', { type: 'file', accept: '.json,application/json' });
  file.addEventListener('change', async () => {
    const f = file.files?.[0];
    if (f) text.value = await f.text();
  });
  const form = h(
    'form',
    { 'data-testid': 'tool-form' },
    field('Tool JSON file', 'file', file),
    field('Tool JSON', 'tool', text, 'Format of reference/bodies/*.json: markers with id, position and optional normal; optional tip, targets, faulty_markers.'),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    h('button', { type: 'submit', 'data-testid': 'tool-upload' }, 'Upload tool'),
  );
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    let body: Tool;
    try {
      body = JSON.parse(text.value);
    } catch (e) {
      showFormError(form, new Error(`Not JSON: ${(e as Error).message}`), []);
      return;
    }
    try {
      const t = await api.post<Tool>('/tools', body);
      go('tools', [t.name ?? body.name]);
    } catch (e) {
      showFormError(form, e, ['tool'], {}, 'tool');
    }
  });
  return h('details', { class: 'upload-tool' }, h('summary', { 'data-testid': 'tool-upload-open' }, 'Upload a tool'), form);
}

/** Marker type codes of NDI `.rom` files. */
const NDI_MARKER_TYPES: Record<number, string> = { 41: 'passive sphere' };

/** The maximum marker angle and the NDI metadata of a tool, when it has them. */
function toolMeta(tool: Tool): HTMLElement | null {
  const rows: [string, string][] = [];
  if (tool.max_marker_angle_deg != null) rows.push(['max marker angle', `${fmt(tool.max_marker_angle_deg)}°`]);
  const n = tool.ndi;
  if (n) {
    rows.push(
      ['NDI manufacturer', n.manufacturer || '—'],
      ['NDI part number', n.part_number || '—'],
      ['min markers', String(n.min_markers)],
      ['max 3-D error', `${fmt(n.max_error_mm)} mm`],
      ['marker type', NDI_MARKER_TYPES[n.marker_type] ? `${n.marker_type} (${NDI_MARKER_TYPES[n.marker_type]})` : String(n.marker_type)],
    );
  }
  if (!rows.length) return null;
  return h(
    'table',
    { class: 'meta', 'data-testid': 'tool-meta' },
    h('tbody', {}, rows.map(([k, v]) => h('tr', {}, h('th', { scope: 'row' }, k), h('td', {}, v)))),
  );
}

/** Creates a tool from an NDI `.rom` file: `POST /tools?format=rom&name=NAME`. */
function romForm(): HTMLElement {
  let file: File | null = null;
  // Whether the name is the user's (kept) or the file's stem (replaced by the next file's).
  let named = false;
  const fileInput = h('input', { type: 'file', accept: '.rom', 'data-testid': 'tool-rom-file' });
  const name = h('input', { type: 'text', required: true, pattern: '[A-Za-z0-9._\\-]{1,64}', maxlength: 64, spellcheck: 'false', autocomplete: 'off', placeholder: 'ndi-8700340', 'data-testid': 'tool-rom-name' });
  const progress = h('div', { class: 'upload-progress' });
  const submit = h('button', { type: 'submit', 'data-testid': 'tool-rom-upload' }, 'Upload .rom');
  fileInput.addEventListener('change', () => {
    file = fileInput.files?.[0] ?? null;
    if (file && (!named || !name.value)) {
      name.value = romToolName(file.name);
      named = false;
    }
  });
  name.addEventListener('input', () => (named = name.value !== ''));
  const form = h(
    'form',
    { 'data-testid': 'tool-rom-form' },
    field('NDI .rom file', 'file', fileInput, 'A tool definition file of NDI Polaris / Vega trackers (binary, 3 to 20 markers).'),
    field('Tool name', 'name', name, 'Letters, digits, ., _ and -, at most 64; defaults to the file name.'),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    submit,
    progress,
  );
  const FIELDS = ['file', 'name'];
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    if (!file) return showFormError(form, fieldError('file', 'Choose a .rom file first.'), FIELDS);
    const wanted = name.value.trim();
    if (!TOOL_NAME.test(wanted)) return showFormError(form, fieldError('name', 'must be 1 to 64 characters of A-Z, a-z, 0-9, ., _ or -'), FIELDS);
    submit.disabled = true;
    progress.replaceChildren(progressBar(0, 'uploading'));
    const { promise } = upload<Tool>(romToolPath(wanted), file, ROM_CONTENT_TYPE, (p) => progress.replaceChildren(progressBar(p, p >= 1 ? 'reading' : 'uploading')));
    try {
      const t = await promise;
      const target = href('tools', [t.name ?? wanted]);
      if (location.hash === target) rerender();
      else go('tools', [t.name ?? wanted]);
    } catch (e) {
      progress.replaceChildren();
      // A taken name (409) belongs to the name; byte offsets (`byte 4`), markers and the body to the file.
      const err = e instanceof ApiError && e.status === 409 && !e.problem.errors?.length ? fieldError('name', e.problem.detail || 'taken', e.problem) : e;
      showFormError(form, err, FIELDS, { body: 'file' }, 'file');
    } finally {
      submit.disabled = false;
    }
  });
  return h('details', { class: 'upload-tool' }, h('summary', { 'data-testid': 'tool-rom-open' }, 'Upload an NDI .rom file'), form);
}

/** An ApiError naming one field (for checks made before sending, and to place a 409 at the name). */
function fieldError(fieldName: string, message: string, base?: ApiError['problem']): ApiError {
  return new ApiError({ ...(base ?? { type: 'about:blank', title: 'Invalid', status: 0, detail: '' }), errors: [{ field: fieldName, message }] });
}
