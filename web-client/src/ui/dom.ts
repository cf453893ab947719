// A tiny element builder and the shared widgets of the pages.
import type { Figure } from '../lib/plots';
import { ApiError } from '../api/client';
import { mapFieldErrors } from '../lib/problem';

type Child = Node | string | number | null | undefined | false | Child[];
type Attrs = Record<string, unknown>;

/** `h('button', { class: 'x', onclick: fn, 'data-testid': 'y' }, 'text')` */
export function h<K extends keyof HTMLElementTagNameMap>(tag: K, attrs: Attrs = {}, ...children: Child[]): HTMLElementTagNameMap[K] {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v == null || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v as EventListener);
    else if (k === 'value' && 'value' in el) (el as HTMLInputElement).value = String(v);
    else if (k === 'checked' || k === 'selected' || k === 'disabled') (el as unknown as Record<string, unknown>)[k] = !!v;
    else el.setAttribute(k, v === true ? '' : String(v));
  }
  append(el, children);
  return el;
}

function append(el: Node, children: Child[]): void {
  for (const c of children) {
    if (c == null || c === false) continue;
    if (Array.isArray(c)) append(el, c);
    else el.appendChild(typeof c === 'object' ? c : document.createTextNode(String(c)));
  }
}

/** Appends children, skipping null, undefined and false. */
export function add(el: Node, ...children: Child[]): void {
  append(el, children);
}

export function clear(el: Element, ...children: Child[]): void {
  el.replaceChildren();
  append(el, children);
}

/** Number formatting for tables: 4 significant figures, small values in exponent form. */
export function fmt(v: unknown, digits = 4): string {
  if (typeof v === 'number') {
    if (!Number.isFinite(v)) return String(v);
    if (v === 0) return '0';
    const a = Math.abs(v);
    if (a < 1e-3 || a >= 1e6) return v.toExponential(digits - 1);
    return Number(v.toPrecision(digits)).toString();
  }
  if (Array.isArray(v)) return `[${v.map((x) => fmt(x, digits)).join(', ')}]`;
  if (v && typeof v === 'object') return JSON.stringify(v);
  return v == null ? '—' : String(v);
}

/** An RFC 3339 time as `2026-12-13 20:52:29` (UTC), the full value on hover. */
export function when(iso: string | null | undefined): HTMLElement | string {
  if (!iso) return '—';
  const m = iso.match(/^(\d{4}-\d{2}-\d{2})T(\d{2}:\d{2}:\d{2})/);
  return m ? h('time', { datetime: iso, title: iso }, `${m[1]} ${m[2]}`) : iso;
}

export function table(headers: string[], rows: Child[][], attrs: Attrs = {}): HTMLTableElement {
  return h(
    'table',
    attrs,
    h('thead', {}, h('tr', {}, headers.map((x) => h('th', {}, x)))),
    h('tbody', {}, rows.map((r) => h('tr', {}, r.map((c) => h('td', {}, c))))),
  );
}

export function progressBar(fraction: number, label = ''): HTMLElement {
  const pct = Number.isFinite(fraction) ? Math.round(Math.min(1, Math.max(0, fraction)) * 100) : null;
  return h(
    'div',
    { class: 'progress', role: 'progressbar', 'aria-valuenow': pct ?? undefined, 'aria-valuemin': 0, 'aria-valuemax': 100 },
    h('div', { class: 'bar' + (pct == null ? ' indeterminate' : ''), style: `width:${pct ?? 100}%` }),
    h('span', {}, pct == null ? label || '…' : `${pct}%${label ? ' ' + label : ''}`),
  );
}

export function empty(text: string, testid?: string): HTMLElement {
  return h('p', { class: 'empty', 'data-testid': testid }, text);
}

export function errorBox(e: unknown): HTMLElement {
  const msg = e instanceof ApiError ? e.message : e instanceof Error ? e.message : String(e);
  return h('p', { class: 'error', role: 'alert' }, msg);
}

/** Shows an error at the fields of a form: `[data-field-error="name"]` slots and a general slot. */
export function showFormError(form: HTMLElement, e: unknown, fields: string[], aliases: Record<string, string> = {}, fallback?: string): void {
  clearFormErrors(form);
  const general = form.querySelector('[data-form-error]');
  if (!(e instanceof ApiError)) {
    if (general) general.textContent = String(e instanceof Error ? e.message : e);
    return;
  }
  const m = mapFieldErrors(e.problem, fields, aliases, fallback);
  for (const [field, messages] of Object.entries(m.byField)) {
    const slot = form.querySelector(`[data-field-error="${field}"]`);
    if (slot) slot.textContent = messages.join('; ');
    form.querySelector(`[name="${field}"]`)?.setAttribute('aria-invalid', 'true');
  }
  if (general) general.textContent = m.general.join('\n');
}

export function clearFormErrors(form: HTMLElement): void {
  form.querySelectorAll('[data-field-error], [data-form-error]').forEach((s) => (s.textContent = ''));
  form.querySelectorAll('[aria-invalid]').forEach((s) => s.removeAttribute('aria-invalid'));
}

/** A labelled form row with an error slot under the control. */
export function field(label: string, name: string, control: HTMLElement, hint?: string): HTMLElement {
  control.setAttribute('name', name);
  control.id ||= `f-${name}-${Math.random().toString(36).slice(2, 7)}`;
  return h(
    'div',
    { class: 'field' },
    h('label', { for: control.id }, label),
    control,
    hint ? h('small', { class: 'hint' }, hint) : null,
    h('div', { class: 'field-error', 'data-field-error': name, role: 'alert' }),
  );
}

// ---- Plotly, loaded on first use (a separate chunk keeps the app shell small) ----

type PlotlyModule = {
  newPlot: (el: HTMLElement, data: unknown[], layout: unknown, config: unknown) => Promise<unknown>;
  purge: (el: HTMLElement) => void;
};
let plotly: Promise<PlotlyModule> | null = null;

export function loadPlotly(): Promise<PlotlyModule> {
  plotly ??= import('plotly.js-dist-min').then((m) => ((m as { default?: PlotlyModule }).default ?? m) as PlotlyModule);
  return plotly;
}

/** A plot container; draws `fig` once Plotly has loaded. */
export function plot(fig: Figure, testid: string, height = 420): HTMLElement {
  const el = h('div', { class: 'plot', 'data-testid': testid, style: `min-height:${(fig.layout.height as number) ?? height}px` });
  loadPlotly()
    .then((P) =>
      P.newPlot(el, fig.data, { autosize: true, height, ...fig.layout }, { responsive: true, displaylogo: false }),
    )
    .then(() => el.setAttribute('data-plotted', 'true'))
    .catch((e) => el.replaceChildren(errorBox(e)));
  return el;
}
