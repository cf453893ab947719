// Sessions: per tracker list, drag-and-drop upload with progress, Table 1/2 statistics.
import type { Session, Stat, StatKey, Tool, Tracker } from '../api/types';
import { STAT_KEYS } from '../api/types';
import { api, ApiError, upload } from '../api/client';
import type { Route } from '../router';
import { go, href } from '../router';
import type { Format, UploadOptions, UploadParam } from '../lib/formats';
import {
  checkUploadOptions,
  contentTypeFor,
  FORMAT_LABELS,
  FORMATS,
  guessFormat,
  isFormat,
  PARAM_INFO,
  REQUIRED_PARAMS,
  takesParam,
  UPLOAD_ACCEPT,
  UPLOAD_PARAMS,
  uploadPath,
} from '../lib/formats';
import { add, clearFormErrors, empty, errorBox, field, fmt, h, progressBar, showFormError, table } from '../ui/dom';

const STAT_UNITS: Record<StatKey, string> = { x: 'mm', y: 'mm', z: 'mm', theta: '°', phi: '°', speed: 'mm/s', tracker_rms: 'mm' };
const STAT_NAMES: Record<StatKey, string> = { x: 'x', y: 'y', z: 'z', theta: 'θ', phi: 'φ', speed: 'speed', tracker_rms: 'tracker RMS' };
const STAT_TITLES: Partial<Record<StatKey, string>> = { tracker_rms: "The tracker's own per-frame RMS error, as the file reports it (NDI CSV)." };

export async function renderSessions(root: HTMLElement, route: Route): Promise<void> {
  if (route.args[0]) return sessionDetail(root, Number(route.args[0]));
  const [trackers, tools] = await Promise.all([api.list<Tracker>('/trackers'), api.list<Tool>('/tools')]);
  const tracker = route.query.get('tracker') ?? trackers[0]?.name;
  add(root, h('h2', {}, 'Sessions'));
  if (!tracker) {
    add(root, empty('Create a tracker first (Trackers page): sessions belong to a tracker.', 'sessions-no-tracker'));
    return;
  }
  const pick = h(
    'select',
    { 'data-testid': 'session-tracker', onchange: (e: Event) => go('sessions', [], { tracker: (e.target as HTMLSelectElement).value }) },
    trackers.map((t) => h('option', { value: t.name, selected: t.name === tracker }, t.name)),
  );
  const listBox = h('div', { 'data-testid': 'session-list' });
  add(
    root,
    h('div', { class: 'row' }, h('label', {}, 'Tracker ', pick)),
    h('div', { class: 'columns' }, h('section', { class: 'card' }, h('h3', {}, 'Upload a session'), uploadForm(tracker, tools, route.query.get('tool'))), h('section', { class: 'card grow' }, h('h3', {}, `Sessions of ${tracker}`), listBox)),
  );
  try {
    const sessions = await api.list<Session>(`/trackers/${encodeURIComponent(tracker)}/sessions`, true);
    add(
      listBox,
      sessions.length
        ? table(
            ['id', 'tool', 'kind', 'frames', 'markers', 'rate (Hz)', 'seen', ''],
            sessions
              .slice()
              .sort((a, b) => b.id - a.id)
              .map((s) => [
                h('a', { href: href('sessions', [s.id]), 'data-testid': `session-${s.id}` }, `#${s.id}`),
                s.tool,
                s.kind,
                String(s.frames),
                s.markers != null ? String(s.markers) : '—',
                fmt(s.frame_rate_hz),
                s.seen_fraction != null ? `${Math.round(s.seen_fraction * 100)}%` : '—',
                h('a', { href: href('jobs', [], { kind: 'pivot_calibration', session: s.id }) }, 'pivot…'),
              ]),
          )
        : empty('No sessions yet: upload one.', 'sessions-empty'),
    );
  } catch (e) {
    add(listBox, errorBox(e));
  }
}

// The form fields the server's problem+json `errors[].field` can name.
const UPLOAD_FIELDS = ['file', 'tool', 'format', ...UPLOAD_PARAMS];

const PARAM_TESTIDS: Record<UploadParam, string> = {
  columns: 'session-columns',
  ndi_tool: 'session-ndi-tool',
  transform: 'session-transform',
  relative_to: 'session-relative-to',
  frame_rate_hz: 'session-frame-rate',
};

function uploadForm(tracker: string, tools: Tool[], preferredTool: string | null): HTMLFormElement {
  let file: File | null = null;
  let guessed: Format | null = null;
  // Whether the format select holds the user's choice (kept) or a guess (replaced by the next file's).
  let picked = false;
  const fileInput = h('input', { type: 'file', 'data-testid': 'session-file', accept: UPLOAD_ACCEPT });
  const fileName = h('span', { class: 'hint' }, 'Drop a session file here, or choose one.');
  const drop = h('div', { class: 'dropzone', 'data-testid': 'dropzone', tabindex: 0 }, fileName, fileInput);
  const format = h(
    'select',
    { 'data-testid': 'session-format' },
    h('option', { value: '' }, 'auto (from the file)'),
    FORMATS.map((f) => h('option', { value: f }, `${f} — ${FORMAT_LABELS[f]}`)),
  );
  const tool = h(
    'select',
    { 'data-testid': 'session-tool', required: true },
    tools.map((t) => h('option', { value: t.name, selected: t.name === (preferredTool ?? 'standard-pointer') }, t.name)),
  );
  // One input per upload parameter; only those of the chosen format are shown (and sent).
  const inputs = {} as Record<UploadParam, HTMLInputElement>;
  const rows = {} as Record<UploadParam, HTMLElement>;
  const hints = {} as Record<UploadParam, HTMLElement>;
  for (const p of UPLOAD_PARAMS) {
    const info = PARAM_INFO[p];
    inputs[p] =
      p === 'frame_rate_hz'
        ? h('input', { type: 'number', min: '0', step: 'any', placeholder: info.placeholder, 'data-testid': PARAM_TESTIDS[p] })
        : h('input', { type: 'text', placeholder: info.placeholder, spellcheck: 'false', autocomplete: 'off', 'data-testid': PARAM_TESTIDS[p] });
    if (p === 'columns') inputs[p].setAttribute('inputmode', 'numeric');
    rows[p] = field(info.label, p, inputs[p], ' ');
    rows[p].dataset.param = p;
    hints[p] = rows[p].querySelector('.hint') as HTMLElement;
  }
  const progress = h('div', { class: 'upload-progress', 'data-testid': 'upload-progress' });
  const submit = h('button', { type: 'submit', 'data-testid': 'session-upload' }, 'Upload');

  /** The format the upload will use: the chosen one, else the file's guess. */
  const effective = (): Format | null => (isFormat(format.value) ? format.value : guessed);
  const showParams = () => {
    const f = effective();
    for (const p of UPLOAD_PARAMS) {
      // Without a format yet, only the frame rate (every format takes it).
      const on = f ? takesParam(f, p) : p === 'frame_rate_hz';
      rows[p].hidden = !on;
      // Marked, not enforced: sent without it, the server's 422 lists the choices the file offers.
      const required = f != null && (REQUIRED_PARAMS[f] ?? []).includes(p);
      rows[p].querySelector('label')!.textContent = PARAM_INFO[p].label + (required ? ' (required)' : '');
      hints[p].textContent = PARAM_INFO[p].hint(f ?? 'json');
    }
  };
  format.addEventListener('change', () => {
    picked = format.value !== '';
    showParams();
  });

  const choose = async (f: File | undefined | null) => {
    if (!f) return;
    file = f;
    guessed = guessFormat(f.name, await f.slice(0, 4096).text());
    fileName.textContent = `${f.name} (${(f.size / 1024).toFixed(1)} KiB${guessed ? `, looks like ${guessed}` : ''})`;
    if (!picked) format.value = guessed ?? '';
    showParams();
  };
  fileInput.addEventListener('change', () => void choose(fileInput.files?.[0]));
  drop.addEventListener('dragover', (e) => {
    e.preventDefault();
    drop.classList.add('over');
  });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', (e) => {
    e.preventDefault();
    drop.classList.remove('over');
    void choose(e.dataTransfer?.files?.[0]);
  });

  const form = h(
    'form',
    { 'data-testid': 'session-form' },
    field('File', 'file', drop),
    field('Format', 'format', format),
    field('Tool', 'tool', tool),
    UPLOAD_PARAMS.map((p) => rows[p]),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    submit,
    progress,
  );
  showParams();
  /** Shows an error; a parameter row it lands on is shown even if the format does not take it. */
  const showError = (e: unknown) => {
    // Row, column and body problems belong to the file.
    showFormError(form, e, UPLOAD_FIELDS, { body: 'file', content_type: 'format', 'content-type': 'format' }, 'file');
    for (const p of UPLOAD_PARAMS) if (rows[p].querySelector('[data-field-error]')?.textContent) rows[p].hidden = false;
  };
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    if (!file) return showFormError(form, new Error('Choose a file first.'), UPLOAD_FIELDS);
    const f = isFormat(format.value) ? format.value : guessFormat(file.name, await file.slice(0, 4096).text());
    if (!f) {
      form.querySelector('[data-field-error="format"]')!.textContent = 'Pick the format: it cannot be told from the file.';
      return;
    }
    const options: UploadOptions = Object.fromEntries(UPLOAD_PARAMS.map((p) => [p, inputs[p].value]));
    const invalid = checkUploadOptions(f, options);
    if (invalid.length) {
      showError(new ApiError({ type: 'about:blank', title: 'Invalid upload options', status: 0, detail: '', errors: invalid }));
      return;
    }
    submit.disabled = true;
    progress.replaceChildren(progressBar(0, 'uploading'));
    const { promise } = upload<Session>(uploadPath(tracker, tool.value, f, options), file, contentTypeFor(f), (p) =>
      progress.replaceChildren(progressBar(p, p >= 1 ? 'processing' : 'uploading')),
    );
    try {
      const s = await promise;
      go('sessions', [s.id]);
    } catch (e) {
      progress.replaceChildren();
      showError(e);
    } finally {
      submit.disabled = false;
    }
  });
  return form;
}

export function statsTable(stats: Session['stats']): HTMLElement {
  if (!stats) return empty('No statistics.');
  const rows = STAT_KEYS.filter((k) => stats[k]).map((k) => {
    const s = stats[k] as Stat;
    const name = `${STAT_NAMES[k]} (${STAT_UNITS[k]})`;
    return [STAT_TITLES[k] ? h('span', { title: STAT_TITLES[k], 'data-testid': `stat-${k}` }, name) : name, fmt(s.min), fmt(s.max), fmt(s.mean), fmt(s.sd), s.count != null ? String(s.count) : '—'];
  });
  return rows.length ? table(['', 'min', 'max', 'mean', 'sd', 'n'], rows, { class: 'stats', 'data-testid': 'session-stats' }) : empty('No statistics.');
}

async function sessionDetail(root: HTMLElement, id: number): Promise<void> {
  const s = await api.get<Session>(`/sessions/${id}`);
  add(
    root,
    h('p', {}, h('a', { href: href('sessions', [], { tracker: s.tracker }) }, `← sessions of ${s.tracker}`)),
    h('h2', { 'data-testid': 'session-title' }, `Session #${s.id}`),
    table(
      ['tracker', 'tool', 'kind', 'format', 'frames', 'markers', 'frame rate (Hz)', 'seen', 'sha256'],
      [[s.tracker, h('a', { href: href('tools', [s.tool]) }, s.tool), s.kind, s.format ?? '—', String(s.frames), fmt(s.markers), fmt(s.frame_rate_hz), s.seen_fraction != null ? `${(s.seen_fraction * 100).toFixed(1)}%` : '—', h('code', {}, (s.sha256 ?? '').slice(0, 12))]],
    ),
    h('h3', {}, 'Statistics (paper Tables 1 and 2)'),
    statsTable(s.stats),
    s.ignored_labels?.length ? h('p', { class: 'hint' }, `Labels not in the tool, ignored: ${s.ignored_labels.join(', ')}`) : null,
    h(
      'div',
      { class: 'row' },
      h('a', { class: 'button', 'data-testid': 'start-pivot', href: href('jobs', [], { kind: 'pivot_calibration', session: s.id }) }, 'Pivot calibration…'),
      h('a', { class: 'button', href: href('jobs', [], { kind: 'reference_body', session: s.id }) }, 'Refine reference body…'),
      h('a', { class: 'button', href: href('jobs', [], { kind: 'fit_error_model', session: s.id, tracker: s.tracker }) }, 'Fit error model…'),
      h('a', { class: 'button', href: href('jobs', [], { kind: 'simulate_visibility', session: s.id }) }, 'Visibility simulation…'),
    ),
  );
}
