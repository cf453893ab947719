// Sessions: per tracker list, drag-and-drop upload with progress, Table 1/2 statistics.
import type { Session, Stat, Tool, Tracker } from '../api/types';
import { STAT_KEYS } from '../api/types';
import { api, upload } from '../api/client';
import type { Route } from '../router';
import { go, href } from '../router';
import { contentTypeFor, FORMAT_LABELS, FORMATS, guessFormat, isFormat, uploadPath } from '../lib/formats';
import { add, clearFormErrors, empty, errorBox, field, fmt, h, progressBar, showFormError, table } from '../ui/dom';

const STAT_UNITS: Record<string, string> = { x: 'mm', y: 'mm', z: 'mm', theta: '°', phi: '°', speed: 'mm/s' };
const STAT_NAMES: Record<string, string> = { x: 'x', y: 'y', z: 'z', theta: 'θ', phi: 'φ', speed: 'speed' };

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

const UPLOAD_FIELDS = ['file', 'tool', 'format', 'frame_rate_hz'];

function uploadForm(tracker: string, tools: Tool[], preferredTool: string | null): HTMLFormElement {
  let file: File | null = null;
  const fileInput = h('input', { type: 'file', 'data-testid': 'session-file', accept: '.json,.csv,.txt,.c3d,.n3d' });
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
  const rate = h('input', { type: 'number', min: '0', step: 'any', placeholder: 'from the file' });
  const progress = h('div', { class: 'upload-progress', 'data-testid': 'upload-progress' });
  const submit = h('button', { type: 'submit', 'data-testid': 'session-upload' }, 'Upload');

  const choose = async (f: File | undefined | null) => {
    if (!f) return;
    file = f;
    const guessed = guessFormat(f.name, await f.slice(0, 4096).text());
    fileName.textContent = `${f.name} (${(f.size / 1024).toFixed(1)} KiB${guessed ? `, looks like ${guessed}` : ''})`;
    if (guessed && !format.value) format.value = guessed;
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
    field('Frame rate (Hz)', 'frame_rate_hz', rate, 'Only when the file has no time stamps.'),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    submit,
    progress,
  );
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    if (!file) return showFormError(form, new Error('Choose a file first.'), UPLOAD_FIELDS);
    const f = format.value || guessFormat(file.name, await file.slice(0, 4096).text());
    if (!f || !isFormat(f)) {
      form.querySelector('[data-field-error="format"]')!.textContent = 'Pick the format: it cannot be told from the file.';
      return;
    }
    submit.disabled = true;
    progress.replaceChildren(progressBar(0, 'uploading'));
    const { promise } = upload<Session>(uploadPath(tracker, tool.value, f, rate.value ? Number(rate.value) : null), file, contentTypeFor(f), (p) =>
      progress.replaceChildren(progressBar(p, p >= 1 ? 'processing' : 'uploading')),
    );
    try {
      const s = await promise;
      go('sessions', [s.id]);
    } catch (e) {
      progress.replaceChildren();
      // Row, column and body problems belong to the file.
      showFormError(form, e, UPLOAD_FIELDS, { body: 'file', content_type: 'format', 'content-type': 'format' }, 'file');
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
    return [`${STAT_NAMES[k]} (${STAT_UNITS[k]})`, fmt(s.min), fmt(s.max), fmt(s.mean), fmt(s.sd), s.count != null ? String(s.count) : '—'];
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
