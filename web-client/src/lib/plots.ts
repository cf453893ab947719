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
