// Tools (rigid bodies): canonical and uploaded; a 3-D plot of markers and normals.
import type { Tool } from '../api/types';
import { api } from '../api/client';
import type { Route } from '../router';
import { go, href } from '../router';
import { toolFigure } from '../lib/plots';
import { add, clearFormErrors, empty, errorBox, field, fmt, h, plot, showFormError, table } from '../ui/dom';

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
          isCanonical(t) ? h('span', { class: 'badge' }, 'canonical') : 'uploaded',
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
  add(root, h('div', { class: 'columns' }, h('section', { class: 'card' }, list, uploadForm()), detail));
  const tool = tools.find((t) => t.name === selected) ?? (selected ? await api.getOrNull<Tool>(`/tools/${encodeURIComponent(selected)}`) : null);
  if (!tool) {
    add(detail, selected ? errorBox(`No tool named ${selected}.`) : empty('Select a tool.'));
    return;
  }
  add(
    detail,
    h('h3', {}, tool.name, isCanonical(tool) ? h('span', { class: 'badge' }, 'canonical') : null),
    tool.description ? h('p', { class: 'hint' }, tool.description) : null,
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
