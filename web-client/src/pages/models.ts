// Viewing an error model: coefficients by named term, the random part, Fig. 8.
import type { ErrorModel, StoredModel } from '../api/types';
import { downloadJson } from '../api/client';
import { coefficientRows, systematicHeatmapFigure } from '../lib/plots';
import { sigmas } from '../lib/model';
import { add, fmt, h, plot, table } from '../ui/dom';

export function modelView(model: ErrorModel | null | undefined, opts: { fileName: string; withPlot?: boolean; testid?: string }): HTMLElement {
  const box = h('div', { class: 'model', 'data-testid': opts.testid ?? 'model-view' });
  if (!model) return box;
  add(box, h('div', { class: 'row' }, h('button', { type: 'button', 'data-testid': 'download-model', onclick: () => downloadJson(opts.fileName, model) }, 'Download model JSON')));
  const sys = model.systematic;
  if (sys) {
    const rows = coefficientRows(sys).map((r) => [
      r.term === '1' ? h('span', { title: 'A constant is not observable from rigid-body data (docs/method.md §4): it comes from the correlation with the other terms.' }, '1 (constant*)') : r.term,
      fmt(r.x),
      fmt(r.y),
      fmt(r.z),
    ]);
    add(
      box,
      h('h4', {}, 'Systematic part f(θ, φ), mm'),
      table(['term', 'X', 'Y', 'Z'], rows, { class: 'coefficients', 'data-testid': 'coefficients' }),
      sys.domain ? h('p', { class: 'hint' }, `Domain: θ ∈ [${sys.domain.theta.map((v) => fmt(v, 3)).join(', ')}]°, φ ∈ [${sys.domain.phi.map((v) => fmt(v, 3)).join(', ')}]°. *The constant is not observable from rigid-body data.`) : null,
    );
    if (opts.withPlot) add(box, plot(systematicHeatmapFigure(sys), 'plot-heatmap', 380));
  } else add(box, h('p', { class: 'hint' }, 'No systematic part.'));
  if (model.random?.covariance) {
    const s = sigmas(model.random.covariance);
    add(
      box,
      h('h4', {}, 'Random part'),
      table(['', 'X', 'Y', 'Z'], [['σ (mm)', fmt(s[0]), fmt(s[1]), fmt(s[2])], ...model.random.covariance.map((row, i) => [`Σ row ${'XYZ'[i]} (mm²)`, ...row.map((v) => fmt(v))])]),
    );
  } else add(box, h('p', { class: 'hint' }, 'No random part.'));
  return box;
}

export function storedModelSummary(m: StoredModel): string {
  return `model ${m.id}, version ${m.version} (${m.created_at})`;
}
