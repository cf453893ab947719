// Pure figure builders: data → Plotly traces and layout. No DOM, no Plotly
// import: the page hands the result to Plotly.newPlot. Figure numbers are
// those of the paper.
import type {
  CalibrationResult,
  LaparoscopeRow,
  LooSample,
  PivotResult,
  SpinCalibrationResult,
  Systematic,
  Tool,
  Vec3,
  VisibilityResult,
} from '../api/types';
import { binnedMeans, covarianceEllipse, evalSystematic, linspace, subsample, termName } from './model';

export type Trace = Record<string, unknown>;
export interface Figure {
  data: Trace[];
  layout: Record<string, unknown>;
}

const AXES = ['x', 'y', 'z'] as const;
const AXIS_COLORS = ['#d62728', '#2ca02c', '#1f77b4'];
const PALETTE = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2', '#7f7f7f'];

const base = (title: string, extra: Record<string, unknown> = {}) => ({
  title: { text: title, font: { size: 14 } },
  margin: { l: 60, r: 20, t: 50, b: 50 },
  legend: { orientation: 'h', y: -0.2 },
  ...extra,
});

/** Tool markers in 3-D with their normals as line segments, faulty markers, tip and targets. */
export function toolFigure(tool: Tool, normalLength = 15): Figure {
  const data: Trace[] = [];
  const ms = tool.markers ?? [];
  data.push({
    type: 'scatter3d',
    mode: 'markers+text',
    name: 'markers',
    x: ms.map((m) => m.position[0]),
    y: ms.map((m) => m.position[1]),
    z: ms.map((m) => m.position[2]),
    text: ms.map((m) => m.id),
    textposition: 'top center',
    marker: { size: 4, color: '#1f77b4' },
  });
  const withNormals = ms.filter((m) => m.normal);
  if (withNormals.length) {
    const x: (number | null)[] = [];
    const y: (number | null)[] = [];
    const z: (number | null)[] = [];
    for (const m of withNormals) {
      const n = unit(m.normal as Vec3);
      const p = m.position;
      x.push(p[0], p[0] + n[0] * normalLength, null);
      y.push(p[1], p[1] + n[1] * normalLength, null);
      z.push(p[2], p[2] + n[2] * normalLength, null);
    }
    data.push({ type: 'scatter3d', mode: 'lines', name: 'normals', x, y, z, line: { color: '#ff7f0e', width: 4 } });
  }
  const faulty = tool.faulty_markers ?? [];
  if (faulty.length) {
    data.push({
      type: 'scatter3d',
      mode: 'markers',
      name: 'faulty markers',
      x: faulty.map((m) => m.position[0]),
      y: faulty.map((m) => m.position[1]),
      z: faulty.map((m) => m.position[2]),
      text: faulty.map((m) => m.id),
      marker: { size: 4, color: '#999', symbol: 'x' },
    });
  }
  const points: [string, Vec3][] = [];
  if (tool.tip) points.push(['tip', tool.tip]);
  for (const [name, p] of Object.entries(tool.targets ?? {})) points.push([name, p]);
  if (points.length) {
    data.push({
      type: 'scatter3d',
      mode: 'markers+text',
      name: 'tip / targets',
      x: points.map((p) => p[1][0]),
      y: points.map((p) => p[1][1]),
      z: points.map((p) => p[1][2]),
      text: points.map((p) => p[0]),
      marker: { size: 5, color: '#d62728', symbol: 'diamond' },
    });
  }
  return {
    data,
    layout: base(`${tool.name}: ${ms.length} markers${faulty.length ? `, ${faulty.length} faulty` : ''}`, {
      scene: { aspectmode: 'data', xaxis: { title: { text: 'x (mm)' } }, yaxis: { title: { text: 'y (mm)' } }, zaxis: { title: { text: 'z (mm)' } } },
      margin: { l: 0, r: 0, t: 40, b: 0 },
    }),
  };
}

/** What `spinAxisFigure` reads of a spin calibration result. */
export type SpinAxis = Pick<SpinCalibrationResult, 'axis'> & Partial<Pick<SpinCalibrationResult, 'tip' | 'uncertainty_deg'>>;

/**
 * The tool of a spin calibration (its markers, the tip) with the shaft axis
 * as a line: from the tip (the result's, else the tool's, else the tool
 * origin) along `axis`, across the markers' extent along the axis (at least
 * `minLength` mm); the line's first point is the tip, its second the end
 * along `axis`.
 */
export function spinAxisFigure(tool: Tool, r: SpinAxis, minLength = 50): Figure {
  const tip = (r.tip ?? tool.tip ?? null) as Vec3 | null;
  const fig = toolFigure({ ...tool, tip });
  const a = unit(r.axis as Vec3);
  const start: Vec3 = tip ?? [0, 0, 0];
  const along = (tool.markers ?? []).map((m) => (m.position[0] - start[0]) * a[0] + (m.position[1] - start[1]) * a[1] + (m.position[2] - start[2]) * a[2]);
  const length = Math.max(minLength, ...along);
  const end: Vec3 = [start[0] + a[0] * length, start[1] + a[1] * length, start[2] + a[2] * length];
  fig.data.push({
    type: 'scatter3d',
    mode: 'lines+markers',
    name: 'shaft axis',
    x: [start[0], end[0]],
    y: [start[1], end[1]],
    z: [start[2], end[2]],
    text: [tip ? 'tip' : 'origin', 'axis'],
    hovertemplate: '%{text}: (%{x:.2f}, %{y:.2f}, %{z:.2f}) mm<extra>shaft axis</extra>',
    line: { color: '#9467bd', width: 6 },
    marker: { size: [3, 6], color: '#9467bd', symbol: ['circle', 'diamond'] },
  });
  const unc = r.uncertainty_deg != null && Number.isFinite(r.uncertainty_deg) ? `, ± ${fmtDeg(r.uncertainty_deg)}° (RMS)` : '';
  fig.layout.title = { text: `${tool.name}: shaft axis [${a.map((v) => v.toFixed(4)).join(', ')}]${unc}`, font: { size: 14 } };
  return fig;
}

const fmtDeg = (v: number) => (Math.abs(v) < 1e-3 && v !== 0 ? v.toExponential(2) : Number(v.toPrecision(3)).toString());

function unit(v: Vec3): Vec3 {
  const n = Math.hypot(v[0], v[1], v[2]) || 1;
  return [v[0] / n, v[1] / n, v[2] / n];
}

/** What `pivotResidualsFigure` reads of a pivot calibration result. */
export type PivotResiduals = Pick<PivotResult, 'residuals_mm' | 'inliers' | 'outliers' | 'pts_rms_mm'> & Partial<Pick<PivotResult, 'pose_frames' | 'method'>>;

/** Above this many poses the residuals are drawn with WebGL. */
const GL_POINTS = 2000;

/**
 * The pointer tip spread |PTS_i| of every pose of a pivot calibration (the
 * result's `residuals_mm`, in pose order): inliers and outliers (red crosses)
 * as two traces, against the pose index, or the session frame of each pose
 * (`pose_frames`, marker sessions); a dashed line at the inliers' PTS RMS.
 * Poses in neither list count as inliers.
 */
export function pivotResidualsFigure(r: PivotResiduals): Figure {
  const res = r.residuals_mm ?? [];
  const frames = r.pose_frames?.length === res.length ? r.pose_frames : null;
  const xOf = (i: number) => (frames ? frames[i] : i);
  const out = new Set((r.outliers ?? []).filter((i) => i >= 0 && i < res.length));
  const outliers = [...out].sort((a, b) => a - b);
  const inliers = res.map((_, i) => i).filter((i) => !out.has(i));
  const type = res.length > GL_POINTS ? 'scattergl' : 'scatter';
  const hover = `${frames ? 'frame %{x}, ' : ''}pose %{customdata}: %{y:.4f} mm<extra>%{fullData.name}</extra>`;
  const series = (name: string, idx: number[], marker: Record<string, unknown>): Trace => ({
    type,
    mode: 'markers',
    name: `${name} (${idx.length})`,
    x: idx.map(xOf),
    y: idx.map((i) => res[i]),
    customdata: idx,
    hovertemplate: hover,
    marker,
  });
  const data: Trace[] = [
    series('inliers', inliers, { size: 5, color: '#1f77b4' }),
    series('outliers', outliers, { size: 8, color: '#d62728', symbol: 'x', line: { width: 1, color: '#d62728' } }),
  ];
  const rms = r.pts_rms_mm;
  const hasRms = rms != null && Number.isFinite(rms);
  return {
    data,
    layout: base(
      `Residual |PTS_i| of every pose: ${res.length} poses, ${outliers.length} outlier${outliers.length === 1 ? '' : 's'}${r.method ? ` (${r.method})` : ''}`,
      {
        xaxis: { title: { text: frames ? 'session frame' : 'pose' } },
        yaxis: { title: { text: '|PTS_i| (mm)' }, rangemode: 'tozero' },
        shapes: hasRms ? [{ type: 'line', xref: 'paper', yref: 'y', x0: 0, x1: 1, y0: rms, y1: rms, line: { dash: 'dash', color: '#555', width: 1.5 } }] : [],
        annotations: hasRms
          ? [{ xref: 'paper', yref: 'y', x: 1, y: rms, xanchor: 'right', yanchor: 'bottom', showarrow: false, text: `PTS RMS (inliers) ${rms.toFixed(3)} mm`, font: { size: 11, color: '#555' } }]
          : [],
      },
    ),
  };
}

/**
 * Fig. 7: leave-one-out errors against θ (top row) and φ (bottom row), one
 * column per tracker axis, with the fitted f along each angle (the other
 * angle at 0), and the samples' mean per 5° bin. Samples are subsampled to
 * `maxPoints` for drawing; the bin means use them all.
 */
export function looFigure(samples: readonly LooSample[] | undefined, sys: Systematic | null | undefined, maxPoints = 4000): Figure {
  const data: Trace[] = [];
  const all = samples ?? [];
  const pts = subsample(all, maxPoints);
  const domain = sys?.domain ?? { theta: [-60, 60], phi: [-60, 60] };
  const grid = { theta: linspace(domain.theta[0], domain.theta[1], 61), phi: linspace(domain.phi[0], domain.phi[1], 61) };
  (['theta', 'phi'] as const).forEach((angle, row) => {
    AXES.forEach((_axis, col) => {
      const n = row * 3 + col + 1;
      const xa = n === 1 ? 'x' : `x${n}`;
      const ya = n === 1 ? 'y' : `y${n}`;
      if (pts.length) {
        data.push({
          type: 'scattergl',
          mode: 'markers',
          name: 'leave-one-out samples',
          legendgroup: 'samples',
          showlegend: n === 1,
          x: pts.map((s) => s[angle]),
          y: pts.map((s) => s.error[col]),
          xaxis: xa,
          yaxis: ya,
          marker: { size: 2, color: '#7f7f7f', opacity: 0.4 },
        });
      }
      if (all.length) {
        const b = binnedMeans(all.map((s) => s[angle]), all.map((s) => s.error[col]), 5);
        data.push({
          type: 'scatter',
          mode: 'markers',
          name: 'mean per 5° bin',
          legendgroup: 'bins',
          showlegend: n === 1,
          x: b.x,
          y: b.y,
          xaxis: xa,
          yaxis: ya,
          marker: { size: 5, color: '#000', symbol: 'circle-open' },
        });
      }
      if (sys) {
        const xs = grid[angle];
        data.push({
          type: 'scatter',
          mode: 'lines',
          name: 'fitted f (other angle 0)',
          legendgroup: 'fit',
          showlegend: n === 1,
          x: xs,
          y: xs.map((v) => evalSystematic(sys, angle === 'theta' ? v : 0, angle === 'phi' ? v : 0)[col]),
          xaxis: xa,
          yaxis: ya,
          line: { color: AXIS_COLORS[col], width: 2 },
        });
      }
    });
  });
  const layout: Record<string, unknown> = base('Leave-one-out errors and the fitted function (Fig. 7)', {
    grid: { rows: 2, columns: 3, pattern: 'independent' },
    height: 560,
  });
  for (let n = 1; n <= 6; n++) {
    const angle = n <= 3 ? 'θ' : 'φ';
    const axis = AXES[(n - 1) % 3].toUpperCase();
    layout[n === 1 ? 'xaxis' : `xaxis${n}`] = { title: { text: `${angle} (°)` } };
    layout[n === 1 ? 'yaxis' : `yaxis${n}`] = { title: { text: `${axis} error (mm)` } };
  }
  return { data, layout };
}

/** x domains of the three heat maps, leaving room for each colour bar. */
const HEAT_DOMAINS: [number, number][] = [
  [0, 0.27],
  [0.355, 0.625],
  [0.71, 0.98],
];

/** Fig. 8: f(θ, φ) per tracker axis as three heat maps over the model's domain. */
export function systematicHeatmapFigure(sys: Systematic, steps = 49): Figure {
  const domain = sys.domain ?? { theta: [-60, 60], phi: [-60, 60] };
  const thetas = linspace(domain.theta[0], domain.theta[1], steps);
  const phis = linspace(domain.phi[0], domain.phi[1], steps);
  const z: number[][][] = [[], [], []];
  for (const phi of phis) {
    const rows = [[], [], []] as number[][];
    for (const theta of thetas) {
      const f = evalSystematic(sys, theta, phi);
      rows[0].push(f[0]);
      rows[1].push(f[1]);
      rows[2].push(f[2]);
    }
    z.forEach((m, k) => m.push(rows[k]));
  }
  const data: Trace[] = AXES.map((axis, k) => ({
    type: 'heatmap',
    name: `f_${axis}`,
    x: thetas,
    y: phis,
    z: z[k],
    xaxis: k === 0 ? 'x' : `x${k + 1}`,
    yaxis: k === 0 ? 'y' : `y${k + 1}`,
    colorscale: 'RdBu',
    zmid: 0,
    colorbar: { x: HEAT_DOMAINS[k][1] + 0.005, xanchor: 'left', len: 0.9, thickness: 10, title: { text: 'mm' } },
    hovertemplate: `θ %{x:.0f}°, φ %{y:.0f}°: f_${axis} %{z:.4f} mm<extra></extra>`,
  }));
  const layout: Record<string, unknown> = base('Systematic error f(θ, φ) per tracker axis (Fig. 8)', { height: 380 });
  AXES.forEach((axis, k) => {
    const n = k === 0 ? '' : String(k + 1);
    layout[`xaxis${n}`] = { domain: HEAT_DOMAINS[k], anchor: `y${n}`, title: { text: `θ (°) — ${axis.toUpperCase()}` } };
    layout[`yaxis${n}`] = { anchor: `x${n}`, title: { text: k === 0 ? 'φ (°)' : '' } };
  });
  return { data, layout };
}

/** Fig. 6: 1-σ ellipses of random-part covariances in the XY, XZ and YZ planes. */
export function randomEllipseFigure(covs: readonly { label: string; covariance: number[][] }[]): Figure {
  const planes: [number, number][] = [
    [0, 1],
    [0, 2],
    [1, 2],
  ];
  const data: Trace[] = [];
  covs.forEach((c, ci) => {
    planes.forEach(([i, j], p) => {
      const e = covarianceEllipse(c.covariance, i, j);
      data.push({
        type: 'scatter',
        mode: 'lines',
        name: c.label,
        legendgroup: c.label,
        showlegend: p === 0,
        x: e.x,
        y: e.y,
        xaxis: p === 0 ? 'x' : `x${p + 1}`,
        yaxis: p === 0 ? 'y' : `y${p + 1}`,
        line: { color: PALETTE[ci % PALETTE.length] },
      });
    });
  });
  const layout: Record<string, unknown> = base('Random component: 1-σ ellipses (Fig. 6)', {
    grid: { rows: 1, columns: 3, pattern: 'independent', xgap: 0.1 },
    height: 360,
  });
  planes.forEach(([i, j], p) => {
    const n = p === 0 ? '' : String(p + 1);
    layout[`xaxis${n}`] = { title: { text: `${AXES[i]} (mm)` }, zeroline: true };
    layout[`yaxis${n}`] = { title: { text: `${AXES[j]} (mm)` }, scaleanchor: `x${n}`, zeroline: true };
  });
  return { data, layout };
}

/** Figs 11–12: E_cal against the number of markers seen, measured, corrected and simulated per model. */
export function visibilityFigure(r: VisibilityResult): Figure {
  const x = r.visible_counts ?? [];
  const data: Trace[] = [
    { type: 'scatter', mode: 'lines+markers', name: 'measured', x, y: r.measured_e_cal_mm ?? [], line: { color: '#000', width: 3 } },
  ];
  if (r.corrected_e_cal_mm?.length) {
    data.push({ type: 'scatter', mode: 'lines+markers', name: 'measured, corrected', x, y: r.corrected_e_cal_mm, line: { color: '#000', dash: 'dash', width: 3 } });
  }
  (r.models ?? []).forEach((m, i) => {
    data.push({ type: 'scatter', mode: 'lines+markers', name: m.label, x, y: m.e_cal_mm, line: { color: PALETTE[i % PALETTE.length] } });
  });
  return {
    data,
    layout: base('Calibration error against markers seen (Figs 11–12)', {
      xaxis: { title: { text: 'markers seen' }, autorange: 'reversed', dtick: 1 },
      yaxis: { title: { text: 'E_cal (mm)' }, rangemode: 'tozero' },
    }),
  };
}

/**
 * The correlation of PTS RMS and E_cal of one calibration model as table text:
 * the number, or `undefined: <reason>` when the server reports none (never a
 * made-up 0).
 */
export function correlationText(m: CalibrationResult['models'][number], digits = 3): string {
  if (m.corr_pts_ecal != null && Number.isFinite(m.corr_pts_ecal)) return Number(m.corr_pts_ecal.toPrecision(digits)).toString();
  return m.corr_pts_ecal_undefined ? `undefined: ${m.corr_pts_ecal_undefined}` : '—';
}

/**
 * Fig. 13: PTS against E_cal per model. Per-repeat points when the result has
 * them; otherwise each model's mean with ±1 sd error bars.
 */
export function calibrationFigure(r: CalibrationResult): Figure {
  const data: Trace[] = [];
  (r.models ?? []).forEach((m, i) => {
    const color = PALETTE[i % PALETTE.length];
    let px: number[] | undefined;
    let py: number[] | undefined;
    if (m.samples?.length) {
      px = m.samples.map((s) => (Array.isArray(s) ? s[0] : s.pts_rms_mm));
      py = m.samples.map((s) => (Array.isArray(s) ? s[1] : s.e_cal_mm));
    } else if (m.pts_rms_samples_mm?.length && m.e_cal_samples_mm?.length) {
      px = m.pts_rms_samples_mm;
      py = m.e_cal_samples_mm;
    }
    const corr = m.corr_pts_ecal != null ? ` (r = ${m.corr_pts_ecal.toFixed(2)})` : m.corr_pts_ecal_undefined ? ` (r undefined: ${m.corr_pts_ecal_undefined})` : '';
    if (px && py) {
      data.push({ type: 'scattergl', mode: 'markers', name: m.label + corr, x: px, y: py, marker: { size: 3, color, opacity: 0.5 } });
    } else {
      data.push({
        type: 'scatter',
        mode: 'markers',
        name: m.label + corr,
        x: [m.pts_rms_mm?.mean],
        y: [m.e_cal_mm?.mean],
        error_x: { type: 'data', array: [m.pts_rms_mm?.sd ?? 0], visible: true, color },
        error_y: { type: 'data', array: [m.e_cal_mm?.sd ?? 0], visible: true, color },
        marker: { size: 10, color },
      });
    }
  });
  return {
    data,
    layout: base('Simulated calibrations: PTS against E_cal (Fig. 13)', {
      xaxis: { title: { text: 'RMS PTS (mm)' }, rangemode: 'tozero' },
      yaxis: { title: { text: 'E_cal (mm)' }, rangemode: 'tozero' },
    }),
  };
}

/** Fig. 16: RMS projected error against obscured IREDs, one line per collar × model. */
export function laparoscopeFigure(rows: readonly LaparoscopeRow[]): Figure {
  const groups = new Map<string, LaparoscopeRow[]>();
  for (const r of rows ?? []) {
    const key = `${r.collar} — ${r.model}`;
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key)!.push(r);
  }
  const data: Trace[] = [...groups.entries()].map(([key, g], i) => {
    g.sort((a, b) => a.obscured - b.obscured);
    const bumpy = /bumpy/i.test(g[0].collar);
    return {
      type: 'scatter',
      mode: 'lines+markers',
      name: key,
      x: g.map((r) => r.obscured),
      y: g.map((r) => r.rms_projected_error_mm),
      line: { color: PALETTE[i % PALETTE.length], dash: bumpy ? 'dash' : 'solid' },
    };
  });
  return {
    data,
    layout: base('Laparoscope: projected target error against obscured IREDs (Fig. 16)', {
      xaxis: { title: { text: 'IREDs obscured' }, dtick: 1 },
      yaxis: { title: { text: 'RMS projected error (mm)' }, rangemode: 'tozero' },
    }),
  };
}

export interface SweepSeries {
  name: string;
  x: number[];
  y: number[];
}

/**
 * Reads the laparoscope distance sweep, whose shape docs/api.md leaves open.
 * Accepts rows `[{collar, model, distance_mm, rms_projected_error_mm, obscured?}]`,
 * series `[{collar, model, distances_mm | distance_mm: [..], rms_projected_error_mm: [..]}]`,
 * or `{distances_mm: [..], rows|series: [...]}` (the distances shared).
 */
export function parseDistanceSweep(sweep: unknown): SweepSeries[] {
  if (!sweep) return [];
  let items: unknown[] = [];
  let shared: number[] | undefined;
  if (Array.isArray(sweep)) items = sweep;
  else if (typeof sweep === 'object') {
    const o = sweep as Record<string, unknown>;
    shared = numArray(o.distances_mm);
    items = (Array.isArray(o.rows) ? o.rows : Array.isArray(o.series) ? o.series : Array.isArray(o.curves) ? o.curves : []) as unknown[];
  }
  const byKey = new Map<string, SweepSeries>();
  for (const it of items) {
    if (!it || typeof it !== 'object') continue;
    const o = it as Record<string, unknown>;
    const name = [o.collar, o.model, o.obscured != null ? `${o.obscured} obscured` : null].filter((v) => v != null && v !== '').join(' — ') || 'sweep';
    const ys = numArray(o.rms_projected_error_mm) ?? numArray(o.rms_mm) ?? numArray(o.errors_mm);
    const xs = numArray(o.distances_mm) ?? numArray(o.distance_mm) ?? shared;
    if (ys && xs) {
      byKey.set(name, { name, x: xs.slice(0, ys.length), y: ys.slice(0, xs.length) });
      continue;
    }
    const x = num(o.distance_mm);
    const y = num(o.rms_projected_error_mm) ?? num(o.rms_mm);
    if (x == null || y == null) continue;
    if (!byKey.has(name)) byKey.set(name, { name, x: [], y: [] });
    const s = byKey.get(name)!;
    s.x.push(x);
    s.y.push(y);
  }
  for (const s of byKey.values()) {
    const order = s.x.map((_, i) => i).sort((a, b) => s.x[a] - s.x[b]);
    s.x = order.map((i) => s.x[i]);
    s.y = order.map((i) => s.y[i]);
  }
  return [...byKey.values()];
}

const num = (v: unknown): number | undefined => (typeof v === 'number' && Number.isFinite(v) ? v : undefined);
const numArray = (v: unknown): number[] | undefined =>
  Array.isArray(v) && v.every((x) => typeof x === 'number') ? (v as number[]) : undefined;

/** Fig. 17: projected error against distance of the target from the collar. */
export function distanceSweepFigure(series: readonly SweepSeries[]): Figure {
  return {
    data: series.map((s, i) => ({
      type: 'scatter',
      mode: 'lines',
      name: s.name,
      x: s.x,
      y: s.y,
      line: { color: PALETTE[i % PALETTE.length], dash: /bumpy/i.test(s.name) ? 'dash' : 'solid' },
    })),
    layout: base('Laparoscope: projected error against target distance (Fig. 17)', {
      xaxis: { title: { text: 'distance from the collar (mm)' } },
      yaxis: { title: { text: 'RMS projected error (mm)' }, rangemode: 'tozero' },
    }),
  };
}

/** Rows of the coefficient table: one per named term. */
export function coefficientRows(sys: Systematic): { term: string; x: number; y: number; z: number }[] {
  return sys.terms.map((t, i) => ({
    term: termLabel(t),
    x: sys.coefficients.x[i],
    y: sys.coefficients.y[i],
    z: sys.coefficients.z[i],
  }));
}

function termLabel(t: { theta: number; phi: number } & { name?: string }): string {
  return t.name ?? termName(t);
}

// ---------- reproduce_paper: the paper's figures from each claim's `figures` ----------

/** One plot of a reproduce_paper result: which claims it draws, the figure, its caption. */
export interface ReproducePlot {
  /** `r3` (R3 with R4), `r5`, `r6`, `r7`: the plot's data-testid is `plot-reproduce-<key>`. */
  key: 'r3' | 'r5' | 'r6' | 'r7';
  claims: string[];
  figure: Figure;
  caption: string;
}

type Obj = Record<string, unknown>;
const obj = (v: unknown): Obj | undefined => (v && typeof v === 'object' && !Array.isArray(v) ? (v as Obj) : undefined);
/** Numbers of an array, a non-number as null (a gap in the line), or undefined when `v` is no array. */
const numsOrGaps = (v: unknown): (number | null)[] | undefined =>
  Array.isArray(v) ? v.map((x) => (typeof x === 'number' && Number.isFinite(x) ? x : null)) : undefined;
const hasFinite = (v: readonly (number | null)[] | undefined) => !!v?.some((x) => x != null);
const str = (v: unknown): string | undefined => (typeof v === 'string' && v ? v : undefined);
/** A number for a caption: 3 significant digits (`—` when there is none). */
const cap = (v: number | undefined, digits = 3) => (v == null ? '—' : Number(v.toPrecision(digits)).toString());

/** The `figures` object of claim `id` (undefined when the claim or its figures are missing). */
export function claimFigures(claims: readonly { id: string; figures?: unknown }[] | undefined, id: string): Obj | undefined {
  return obj((claims ?? []).find((c) => c?.id === id)?.figures);
}

/**
 * R4's averaging range and means: `visible_range` [lo, hi], `mean_measured_mm`
 * and `mean_corrected_mm`, or the older `mean_<lo>_to_<hi>_measured_mm` /
 * `mean_<lo>_to_<hi>_corrected_mm` keys (the range read from their names).
 */
export function r4Summary(f: Obj | undefined): { range?: [number, number]; measured?: number; corrected?: number; drop?: number } {
  if (!f) return {};
  const vr = numsOrGaps(f.visible_range);
  let range: [number, number] | undefined = vr?.length === 2 && vr[0] != null && vr[1] != null ? [vr[0], vr[1]] : undefined;
  let measured = num(f.mean_measured_mm);
  let corrected = num(f.mean_corrected_mm);
  for (const [k, v] of Object.entries(f)) {
    const m = /^mean_(\d+)_to_(\d+)_(measured|corrected)_mm$/.exec(k);
    if (!m || num(v) == null) continue;
    range ??= [Number(m[1]), Number(m[2])];
    if (m[3] === 'measured') measured ??= num(v);
    else corrected ??= num(v);
  }
  return { range, measured, corrected, drop: num(f.drop_percent) };
}

/**
 * Figs 11–12 (R3, R4): E_cal against the markers seen (22 → 3), the measured
 * curve, one line per simulated model, and R4's corrected curve, R4's
 * averaging range shaded. Null when R3 has no curve to draw.
 */
export function reproduceVisibilityPlot(r3: Obj | undefined, r4: Obj | undefined): ReproducePlot | null {
  const x = numsOrGaps(r3?.visible_counts) ?? numsOrGaps(r4?.visible_counts);
  if (!x?.length) return null;
  const models = (Array.isArray(r3?.models) ? r3.models : []).map(obj).filter((m): m is Obj => !!m);
  const fig = visibilityFigure({
    visible_counts: x,
    measured_e_cal_mm: numsOrGaps(r3?.measured_e_cal_mm) ?? numsOrGaps(r4?.measured_e_cal_mm) ?? [],
    models: models.map((m, i) => ({ label: str(m.label) ?? `model ${i + 1}`, e_cal_mm: numsOrGaps(m.e_cal_mm) ?? [] })),
  } as unknown as VisibilityResult);
  const corrected = numsOrGaps(r4?.corrected_e_cal_mm);
  if (hasFinite(corrected)) {
    const cx = numsOrGaps(r4?.visible_counts) ?? x;
    fig.data.splice(1, 0, { type: 'scatter', mode: 'lines+markers', name: 'corrected (R4)', x: cx, y: corrected, line: { color: '#000', dash: 'dash', width: 3 } });
  }
  if (!fig.data.some((t) => hasFinite(t.y as (number | null)[]))) return null;
  const s = r4Summary(r4);
  if (s.range) {
    fig.layout.shapes = [{ type: 'rect', xref: 'x', yref: 'paper', x0: s.range[0] - 0.5, x1: s.range[1] + 0.5, y0: 0, y1: 1, fillcolor: '#000', opacity: 0.06, line: { width: 0 }, layer: 'below' }];
    fig.layout.annotations = [{ xref: 'x', yref: 'paper', x: (s.range[0] + s.range[1]) / 2, y: 1, yanchor: 'bottom', showarrow: false, text: `R4: ${s.range[0]}–${s.range[1]} seen`, font: { size: 11, color: '#555' } }];
  }
  const xs = x.filter((v): v is number => v != null);
  if (xs.length) fig.layout.xaxis = { ...(fig.layout.xaxis as Obj), autorange: false, range: [Math.max(...xs) + 0.5, Math.min(...xs) - 0.5] }; // 22 → 3, left to right
  fig.layout.title = { text: 'R3/R4: E_cal against markers seen (Figs 11–12)', font: { size: 14 } };
  fig.layout.height = 480;
  const parts = [
    `E_cal of the calibration with the markers masked one by one (${x[0]} → ${x[x.length - 1]} seen): measured, ${models.length} simulated model${models.length === 1 ? '' : 's'}`,
  ];
  if (hasFinite(corrected)) parts[0] += ', and the measured poses corrected by the fitted model (R4)';
  if (s.range || s.measured != null || s.drop != null) {
    const range = s.range ? ` over ${s.range[0]}–${s.range[1]} seen (shaded)` : '';
    parts.push(`R4: mean E_cal${range} ${cap(s.measured)} mm measured, ${cap(s.corrected)} mm corrected${s.drop != null ? `, a drop of ${cap(s.drop)} %` : ''}`);
  }
  return { key: 'r3', claims: ['R3', 'R4'], figure: fig, caption: parts.join('. ') + '.' };
}

/** Fig. 13 (R5): mean E_cal and mean PTS RMS (± 1 sd) of the simulated calibrations, grouped per model. */
export function reproduceCalibrationPlot(r5: Obj | undefined): ReproducePlot | null {
  const models = (Array.isArray(r5?.models) ? r5.models : []).map(obj).filter((m): m is Obj => !!m);
  const stat = (m: Obj, k: string, s: 'mean' | 'sd') => num(obj(m[k])?.[s]) ?? null;
  const labels = models.map((m, i) => str(m.label) ?? `model ${i + 1}`);
  const bars = (name: string, k: string, color: string): Trace => ({
    type: 'bar',
    name,
    x: labels,
    y: models.map((m) => stat(m, k, 'mean')),
    error_y: { type: 'data', array: models.map((m) => stat(m, k, 'sd') ?? 0), visible: true, color: '#333', thickness: 1 },
    marker: { color },
    hovertemplate: `%{x}: ${name} %{y:.4f} mm<extra></extra>`,
  });
  const data = [bars('mean E_cal', 'e_cal_mm', PALETTE[0]), bars('mean PTS RMS', 'pts_rms_mm', PALETTE[1])];
  if (!data.some((t) => hasFinite(t.y as (number | null)[]))) return null;
  const ratio = num(r5?.ratio_two_component_to_model3);
  const corr = num(r5?.max_abs_corr);
  const n = num(r5?.repeats);
  const poses = num(r5?.poses);
  const caption = [
    `Mean over ${n != null ? `${n} ` : ''}simulated calibrations${poses != null ? ` of ${poses} poses` : ''} per model, ± 1 sd`,
    `two-component / model 3 E_cal ratio ${ratio != null ? `${cap(ratio)}×` : '—'}`,
    `max |corr(PTS, E_cal)| ${corr != null ? cap(corr) : r5 && 'max_abs_corr' in r5 ? 'undefined' : '—'}`,
  ].join('; ');
  return {
    key: 'r5',
    claims: ['R5'],
    figure: {
      data,
      layout: base('R5: simulated calibrations, E_cal and PTS per model (Fig. 13)', {
        barmode: 'group',
        xaxis: { title: { text: 'model' } },
        yaxis: { title: { text: 'mm' }, rangemode: 'tozero' },
      }),
    },
    caption: caption + '.',
  };
}

/** Fig. 16 (R6): RMS projected target error against obscured IREDs, flat and bumpy collar × two-component and independent model. */
export function reproduceLaparoscopePlot(r6: Obj | undefined): ReproducePlot | null {
  const rows = (Array.isArray(r6?.rows) ? r6.rows : []).map(obj).filter((r): r is Obj => !!r && num(r.obscured) != null);
  const series: [string, string, string][] = [
    ['flat_two_component', 'collar-flat', 'two-component'],
    ['bumpy_two_component', 'collar-bumpy', 'two-component'],
    ['flat_independent', 'collar-flat', 'independent'],
    ['bumpy_independent', 'collar-bumpy', 'independent'],
  ];
  const lap: LaparoscopeRow[] = [];
  for (const [k, collar, model] of series)
    for (const r of rows) {
      const y = num(r[k]);
      if (y != null) lap.push({ collar, model, obscured: num(r.obscured)!, rms_projected_error_mm: y } as LaparoscopeRow);
    }
  if (!lap.length) return null;
  const fig = laparoscopeFigure(lap);
  fig.layout.title = { text: 'R6: laparoscope, projected target error against obscured IREDs (Fig. 16)', font: { size: 14 } };
  const gap = num(r6?.gap_at_6_mm);
  const failures = Array.isArray(r6?.failures) ? r6.failures.filter((f) => typeof f === 'string') : [];
  // The independent model's two lines may be one (collar orientation makes no difference): say so, the dashed one hides the other.
  const same = rows.every((r) => num(r.flat_independent) == null || num(r.bumpy_independent) == null || Math.abs((r.flat_independent as number) - (r.bumpy_independent as number)) <= 1e-9 * Math.abs(r.flat_independent as number));
  const caption = `Dashed: bumpy collar${same ? ' (under the independent model it coincides with the flat one)' : ''}. Two-component gap, bumpy − flat, at 6 obscured IREDs: ${gap != null ? `${cap(gap)} mm` : '—'}${
    failures.length ? `; fails: ${failures.join('; ')}` : ''
  }.`;
  return { key: 'r6', claims: ['R6'], figure: fig, caption };
}

/** Fig. 17 (R7): RMS projected error of the flat and the bumpy collar against the distance along the scope axis from the centroid of the IREDs seen. */
export function reproduceDistancePlot(r7: Obj | undefined): ReproducePlot | null {
  const pts = (Array.isArray(r7?.points) ? r7.points : []).map(obj).filter((p): p is Obj => !!p && num(p.distance_mm) != null);
  pts.sort((a, b) => (a.distance_mm as number) - (b.distance_mm as number));
  const series: SweepSeries[] = (['flat', 'bumpy'] as const)
    .map((k) => {
      const ps = pts.filter((p) => num(p[k]) != null);
      return { name: `${k} collar (two-component)`, x: ps.map((p) => p.distance_mm as number), y: ps.map((p) => p[k] as number) };
    })
    .filter((s) => s.x.length);
  if (!series.length) return null;
  const fig = distanceSweepFigure(series);
  fig.data.forEach((t) => (t.mode = 'lines+markers'));
  const cross = num(r7?.first_distance_flat_below_mm);
  fig.layout.title = { text: 'R7: projected error against distance along the scope axis (Fig. 17)', font: { size: 14 } };
  fig.layout.xaxis = { title: { text: 'distance from the centroid of the IREDs seen, along the scope axis (mm)' } };
  if (cross != null) {
    fig.layout.shapes = [{ type: 'line', xref: 'x', yref: 'paper', x0: cross, x1: cross, y0: 0, y1: 1, line: { dash: 'dot', color: '#555', width: 1.5 } }];
    fig.layout.annotations = [{ xref: 'x', yref: 'paper', x: cross, y: 1, xanchor: 'left', yanchor: 'bottom', showarrow: false, text: ` flat below bumpy from ${cap(cross)} mm`, font: { size: 11, color: '#555' } }];
  }
  const within = r7?.within_15_percent_at_0;
  const parts = [`Dashed: bumpy collar. Flat below bumpy first at ${cross != null ? `${cap(cross)} mm` : r7 && 'first_distance_flat_below_mm' in r7 ? 'no distance' : '—'}`];
  if (typeof within === 'boolean') parts.push(`at 0 mm bumpy ${within ? 'is' : 'is NOT'} within 15 % of flat`);
  const failing = numsOrGaps(r7?.failing_distances_mm)?.filter((d) => d != null);
  if (failing?.length) parts.push(`not below at ${failing.join(', ')} mm`);
  return { key: 'r7', claims: ['R7'], figure: fig, caption: parts.join('; ') + '.' };
}

/** The reproduce_paper result's plots (R3/R4, R5, R6, R7), each skipped when its claim has no figures to draw. */
export function reproducePlots(claims: readonly { id: string; figures?: unknown }[] | undefined): ReproducePlot[] {
  const f = (id: string) => claimFigures(claims, id);
  return [reproduceVisibilityPlot(f('R3'), f('R4')), reproduceCalibrationPlot(f('R5')), reproduceLaparoscopePlot(f('R6')), reproduceDistancePlot(f('R7'))].filter(
    (p): p is ReproducePlot => p != null,
  );
}
