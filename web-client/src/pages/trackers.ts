// Trackers: create, list; per tracker the active model and its version history,
// and the Predict error and Correct a pose panels (realtime.ts).
import type { StoredModel, Tracker } from '../api/types';
import { api, ApiError, asList } from '../api/client';
import type { Route } from '../router';
import { go, href, rerender } from '../router';
import { add, clearFormErrors, empty, errorBox, field, fmt, h, showFormError, table, when } from '../ui/dom';
import { modelView, storedModelSummary } from './models';
import { correctPanel, predictPanel } from './realtime';

const FIELDS = ['name', 'vendor', 'model', 'serial', 'notes'];

export async function renderTrackers(root: HTMLElement, route: Route): Promise<void> {
  const selected = route.args[0];
  const listBox = h('div', { 'data-testid': 'tracker-list' });
  const form = createForm(async (t) => go('trackers', [t.name]));
  add(
    root,
    h('h2', {}, 'Trackers'),
    h('div', { class: 'columns' }, h('section', { class: 'card' }, h('h3', {}, 'New tracker'), form), h('section', { class: 'card grow' }, h('h3', {}, 'All trackers'), listBox)),
  );
  const trackers = await api.list<Tracker>('/trackers');
  add(
    listBox,
    trackers.length
      ? table(
          ['name', 'vendor', 'model', 'serial', 'active model', 'created'],
          trackers.map((t) => [
            h('a', { href: href('trackers', [t.name]), 'data-testid': `tracker-${t.name}` }, t.name),
            t.vendor ?? '',
            t.model ?? '',
            t.serial ?? '',
            t.active_model_id != null ? `#${t.active_model_id}` : '—',
            when(t.created_at),
          ]),
        )
      : empty('No trackers yet: create one.', 'trackers-empty'),
  );
  if (selected) {
    const t = trackers.find((x) => x.name === selected) ?? (await api.getOrNull<Tracker>(`/trackers/${encodeURIComponent(selected)}`));
    const detail = h('section', { class: 'card', 'data-testid': 'tracker-detail' });
    add(root, detail);
    if (!t) add(detail, errorBox(`No tracker named ${selected}.`));
    else {
      add(root, predictPanel(t), correctPanel(t));
      await trackerDetail(detail, t);
    }
  }
}

function createForm(onCreated: (t: Tracker) => void): HTMLFormElement {
  const form = h(
    'form',
    { 'data-testid': 'tracker-form' },
    field('Name', 'name', h('input', { required: true, pattern: '[A-Za-z0-9._\\-]{1,64}', placeholder: 'certus-1', 'data-testid': 'tracker-name' }), 'Letters, digits, . _ -; up to 64.'),
    field('Vendor', 'vendor', h('input', { placeholder: 'NDI' })),
    field('Model', 'model', h('input', { placeholder: 'Optotrak Certus' })),
    field('Serial', 'serial', h('input', {})),
    field('Notes', 'notes', h('textarea', { rows: 2 })),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    h('button', { type: 'submit', 'data-testid': 'tracker-create' }, 'Create tracker'),
  );
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    const data = new FormData(form);
    const body: Record<string, string> = {};
    for (const f of FIELDS) {
      const v = String(data.get(f) ?? '').trim();
      if (v) body[f] = v;
    }
    try {
      onCreated(await api.post<Tracker>('/trackers', body));
    } catch (e) {
      showFormError(form, e, FIELDS);
    }
  });
  return form;
}

async function trackerDetail(box: HTMLElement, t: Tracker): Promise<void> {
  const name = encodeURIComponent(t.name);
  add(
    box,
    h('h3', {}, `Tracker ${t.name}`),
    h('p', { class: 'hint' }, [t.vendor, t.model, t.serial && `serial ${t.serial}`].filter(Boolean).join(' · ') || 'no vendor details', t.notes ? ` — ${t.notes}` : ''),
    h('div', { class: 'row' }, h('a', { class: 'button', href: href('sessions', [], { tracker: t.name }) }, 'Sessions'), h('a', { class: 'button', href: href('jobs', [], { kind: 'fit_error_model', tracker: t.name }) }, 'Fit an error model')),
  );
  const active = h('div', { 'data-testid': 'active-model' });
  const versions = h('div', { 'data-testid': 'model-versions' });
  add(box, h('h4', {}, 'Active model'), active, h('h4', {}, 'Version history'), versions, importForm(t));

  try {
    const m = await api.getOrNull<StoredModel>(`/trackers/${name}/model`);
    if (!m) add(active, empty('No active model. Fit one (Jobs → fit_error_model) or import one below, then activate it.', 'no-active-model'));
    else add(active, h('p', {}, storedModelSummary(m)), modelView(m.model, { fileName: `${t.name}-model-${m.id}.json`, withPlot: true }));
  } catch (e) {
    add(active, errorBox(e));
  }
  try {
    const list = await api.getOrNull<unknown>(`/trackers/${name}/models`);
    const models = asList<StoredModel>(list);
    if (!models.length) {
      add(versions, empty(list === null ? 'Model versions are not available on this server yet.' : 'No model versions yet.', 'no-models'));
      return;
    }
    const view = h('div', {});
    add(
      versions,
      table(
        ['version', 'id', 'created', 'source', ''],
        models
          .slice()
          .sort((a, b) => b.version - a.version)
          .map((m) => [
            String(m.version),
            `#${m.id}`,
            when(m.created_at),
            fmt(m.source),
            h(
              'span',
              { class: 'row' },
              m.id === t.active_model_id ? h('strong', {}, 'active') : h('button', { type: 'button', onclick: () => activate(t, m.id, box) }, 'Activate'),
              h('button', { type: 'button', onclick: () => showModel(view, t, m) }, 'View'),
            ),
          ]),
      ),
      view,
    );
  } catch (e) {
    add(versions, errorBox(e));
  }
}

async function showModel(view: HTMLElement, t: Tracker, m: StoredModel): Promise<void> {
  const full = m.model ? m : await api.get<StoredModel>(`/models/${m.id}`);
  view.replaceChildren(h('h4', {}, storedModelSummary(full)), modelView(full.model, { fileName: `${t.name}-model-${m.id}.json`, withPlot: true }));
}

async function activate(t: Tracker, id: number, box: HTMLElement): Promise<void> {
  try {
    await api.put(`/trackers/${encodeURIComponent(t.name)}/active-model`, { model_id: id });
    rerender();
  } catch (e) {
    box.prepend(errorBox(e));
  }
}

function importForm(t: Tracker): HTMLElement {
  const input = h('input', { type: 'file', accept: '.json,application/json' });
  const form = h(
    'form',
    { class: 'inline' },
    field('Import a model JSON (format of reference/table3-model.json)', 'model', input),
    h('div', { class: 'form-error', 'data-form-error': '', role: 'alert' }),
    h('button', { type: 'submit' }, 'Import'),
  );
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearFormErrors(form);
    const file = input.files?.[0];
    if (!file) return;
    try {
      const body = JSON.parse(await file.text());
      await api.post(`/trackers/${encodeURIComponent(t.name)}/models`, body);
      rerender();
    } catch (e) {
      showFormError(form, e instanceof SyntaxError ? new Error(`Not JSON: ${e.message}`) : e, ['model'], {}, e instanceof ApiError ? 'model' : undefined);
    }
  });
  return h('details', {}, h('summary', {}, 'Import a model'), form);
}
