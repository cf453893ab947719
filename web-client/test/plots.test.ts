import { describe, expect, it } from 'vitest';
import table3 from '../../reference/table3-model.json';
import composite from '../../reference/bodies/composite.json';
import pointer from '../../reference/bodies/standard-pointer.json';
import type { Mat3, Systematic, Tool } from '../src/api/types';
import {
  calibrationFigure,
  correlationText,
  coefficientRows,
  distanceSweepFigure,
  laparoscopeFigure,
  looFigure,
  parseDistanceSweep,
  pivotResidualsFigure,
  randomEllipseFigure,
  spinAxisFigure,
  systematicHeatmapFigure,
  toolFigure,
  visibilityFigure,
} from '../src/lib/plots';

const sys = table3.systematic as Systematic;

describe('toolFigure', () => {
  const fig = toolFigure(composite as unknown as Tool, 10);
  it('plots the active markers, their normals, the faulty ones and the tip', () => {
    const [markers, normals, faulty, tip] = fig.data as Record<string, any>[];
    expect(markers.type).toBe('scatter3d');
    expect(markers.x).toHaveLength(22);
    expect(normals.mode).toBe('lines');
    expect(normals.x).toHaveLength(22 * 3); // start, end, gap per marker
    expect(faulty.x).toHaveLength(4);
    expect(tip.text).toContain('tip');
  });
  it('draws each normal as a unit vector scaled to the given length', () => {
    const n = fig.data[1] as { x: number[]; y: number[]; z: number[] };
    const len = Math.hypot(n.x[1] - n.x[0], n.y[1] - n.y[0], n.z[1] - n.z[0]);
    expect(len).toBeCloseTo(10, 9);
    expect(n.x[2]).toBeNull();
  });
  it('handles a tool without normals, faulty markers or tip', () => {
    const f = toolFigure({ name: 't', markers: [{ id: 'A', position: [0, 0, 0] }, { id: 'B', position: [1, 0, 0] }, { id: 'C', position: [0, 1, 0] }] });
    expect(f.data).toHaveLength(1);
  });
});

describe('spinAxisFigure', () => {
  const tool = pointer as unknown as Tool;
  const a: [number, number, number] = [0.1 / Math.hypot(0.1, 1, 0.05), 1 / Math.hypot(0.1, 1, 0.05), -0.05 / Math.hypot(0.1, 1, 0.05)];
  const axisOf = (f: ReturnType<typeof spinAxisFigure>) => f.data.find((t) => t.name === 'shaft axis') as Record<string, any>;
  it('draws the tool with the tip and the shaft axis as a line from the tip along the axis', () => {
    const f = spinAxisFigure(tool, { axis: a, tip: [0, -131, 0.5], uncertainty_deg: 0.012 });
    expect(f.data[0]).toMatchObject({ type: 'scatter3d', name: 'markers' });
    const tip = f.data.find((t) => t.name === 'tip / targets') as Record<string, any>;
    expect([tip.x[0], tip.y[0], tip.z[0]]).toEqual([0, -131, 0.5]);
    const line = axisOf(f);
    expect(line.type).toBe('scatter3d');
    expect([line.x[0], line.y[0], line.z[0]]).toEqual([0, -131, 0.5]);
    const d = [line.x[1] - line.x[0], line.y[1] - line.y[0], line.z[1] - line.z[0]];
    const len = Math.hypot(d[0], d[1], d[2]);
    d.forEach((v, i) => expect(v / len).toBeCloseTo(a[i], 12));
    // Across the markers' extent along the axis (the pointer's markers are ~130 mm from the tip).
    expect(len).toBeGreaterThan(120);
    expect((f.layout.title as any).text).toContain('0.012°');
  });
  it('normalises the axis, and falls back to the tool tip, then the tool origin', () => {
    const scaled = axisOf(spinAxisFigure(tool, { axis: [0, 2, 0] }));
    expect([scaled.x[0], scaled.y[0], scaled.z[0]]).toEqual(tool.tip);
    expect(scaled.x[1] - scaled.x[0]).toBeCloseTo(0, 12);
    const bare = { name: 'b', markers: [{ id: 'A', position: [0, 0, 10] as [number, number, number] }, { id: 'B', position: [5, 0, 0] as [number, number, number] }, { id: 'C', position: [0, 5, 0] as [number, number, number] }] };
    const f = spinAxisFigure(bare, { axis: [0, 0, 1] }, 20);
    const line = axisOf(f);
    expect([line.x[0], line.y[0], line.z[0]]).toEqual([0, 0, 0]);
    expect(line.z[1]).toBe(20); // at least minLength
    expect(line.text[0]).toBe('origin');
    expect(f.data.some((t) => t.name === 'tip / targets')).toBe(false);
  });
});

describe('pivotResidualsFigure', () => {
  const r = { residuals_mm: [0.1, 0.2, 5, 0.3, 7], inliers: [0, 1, 3], outliers: [4, 2], pts_rms_mm: 0.216, method: 'ransac' as const };
  it('draws inliers and outliers (red crosses) as two traces against the pose index', () => {
    const f = pivotResidualsFigure(r);
    expect(f.data).toHaveLength(2);
    const [inl, out] = f.data as Record<string, any>[];
    expect(inl).toMatchObject({ type: 'scatter', mode: 'markers', name: 'inliers (3)', x: [0, 1, 3], y: [0.1, 0.2, 0.3], customdata: [0, 1, 3] });
    expect(out).toMatchObject({ name: 'outliers (2)', x: [2, 4], y: [5, 7], customdata: [2, 4] });
    expect(out.marker).toMatchObject({ symbol: 'x', color: '#d62728' });
    expect((f.layout.xaxis as any).title.text).toBe('pose');
    expect((f.layout.title as any).text).toContain('5 poses, 2 outliers (ransac)');
  });
  it('marks the PTS RMS with a horizontal line across the plot', () => {
    const [line] = pivotResidualsFigure(r).layout.shapes as any[];
    expect(line).toMatchObject({ type: 'line', xref: 'paper', x0: 0, x1: 1, y0: 0.216, y1: 0.216 });
  });
  it('puts each pose at its session frame when the result has pose_frames', () => {
    const f = pivotResidualsFigure({ ...r, pose_frames: [10, 11, 13, 20, 21] });
    expect(f.data[0].x).toEqual([10, 11, 20]);
    expect(f.data[1].x).toEqual([13, 21]);
    expect(f.data[1].customdata).toEqual([2, 4]);
    expect((f.layout.xaxis as any).title.text).toBe('session frame');
    // pose_frames that do not match the residuals are ignored.
    expect(pivotResidualsFigure({ ...r, pose_frames: [1, 2] }).data[0].x).toEqual([0, 1, 3]);
  });
  it('keeps an empty outliers trace when every pose is an inlier, and counts unlisted poses as inliers', () => {
    const f = pivotResidualsFigure({ residuals_mm: [0.1, 0.2, 0.3], inliers: [0, 1], outliers: [], pts_rms_mm: 0.2 });
    expect(f.data.map((t) => t.name)).toEqual(['inliers (3)', 'outliers (0)']);
    expect(f.data[1].x).toEqual([]);
  });
  it('switches to WebGL for many poses, and draws no line without an RMS', () => {
    const many = Array.from({ length: 2500 }, (_, i) => i * 1e-4);
    const f = pivotResidualsFigure({ residuals_mm: many, inliers: many.map((_, i) => i), outliers: [], pts_rms_mm: Number.NaN });
    expect(f.data[0].type).toBe('scattergl');
    expect(f.layout.shapes).toEqual([]);
  });
});

describe('looFigure (Fig. 7)', () => {
  const samples = Array.from({ length: 50 }, (_, i) => ({ theta: i - 25, phi: 25 - i, error: [i * 1e-3, 0, -i * 1e-3] as [number, number, number] }));
  it('draws samples and the fitted curve in six panels', () => {
    const f = looFigure(samples, sys);
    expect(f.data).toHaveLength(18); // samples, bin means, curve × 6 panels
    const axes = new Set(f.data.map((t) => t.xaxis));
    expect(axes.size).toBe(6);
    const zCurveVsTheta = f.data.find((t) => t.xaxis === 'x3' && t.mode === 'lines') as { x: number[]; y: number[] };
    expect(zCurveVsTheta.x[30]).toBe(0);
    expect(zCurveVsTheta.y[30]).toBeCloseTo(-0.095, 9);
  });
  it('degrades to curves only, or samples only', () => {
    expect(looFigure(undefined, sys).data.every((t) => t.mode === 'lines')).toBe(true);
    expect(looFigure(samples, null).data).toHaveLength(12);
    expect(looFigure(samples, sys, 10).data[0].x).toHaveLength(10);
  });
});

describe('systematicHeatmapFigure (Fig. 8)', () => {
  it('evaluates f over the domain per axis', () => {
    const f = systematicHeatmapFigure(sys, 5);
    expect(f.data).toHaveLength(3);
    const z = f.data[2].z as number[][];
    expect(z).toHaveLength(5);
    expect(z[2][2]).toBeCloseTo(-0.095, 9); // θ = φ = 0 in the middle
    expect(f.data[0].x).toEqual([-60, -30, 0, 30, 60]);
  });
});

describe('randomEllipseFigure (Fig. 6)', () => {
  it('draws three planes per covariance', () => {
    const f = randomEllipseFigure([
      { label: 'a', covariance: table3.random.covariance as Mat3 },
      { label: 'b', covariance: table3.random.covariance as Mat3 },
    ]);
    expect(f.data).toHaveLength(6);
    expect(f.data.filter((t) => t.showlegend)).toHaveLength(2);
  });
});

describe('visibilityFigure (Figs 11–12)', () => {
  it('has measured, corrected and per-model curves', () => {
    const f = visibilityFigure({
      visible_counts: [22, 10, 3],
      measured_e_cal_mm: [0.1, 0.2, 0.9],
      corrected_e_cal_mm: [0.1, 0.15, 0.4],
      models: [{ label: 'two-component', e_cal_mm: [0.1, 0.2, 0.8] }],
    });
    expect(f.data.map((t) => t.name)).toEqual(['measured', 'measured, corrected', 'two-component']);
  });
  it('omits a missing corrected curve', () => {
    expect(visibilityFigure({ visible_counts: [3], measured_e_cal_mm: [1] }).data).toHaveLength(1);
  });
});

describe('calibrationFigure (Fig. 13)', () => {
  it('draws means with sd error bars when there are no per-repeat values', () => {
    const f = calibrationFigure({ models: [{ label: 'm', pts_rms_mm: { mean: 0.2, median: 0.2, sd: 0.01 }, e_cal_mm: { mean: 0.1, median: 0.09, sd: 0.03 }, corr_pts_ecal: 0.05 }] });
    expect(f.data[0]).toMatchObject({ x: [0.2], y: [0.1], name: 'm (r = 0.05)' });
    expect((f.data[0].error_y as { array: number[] }).array).toEqual([0.03]);
  });
  it('draws per-repeat points when present', () => {
    const f = calibrationFigure({ models: [{ label: 'm', pts_rms_mm: { mean: 0 }, e_cal_mm: { mean: 0 }, samples: [{ pts_rms_mm: 1, e_cal_mm: 2 }] }] });
    expect(f.data[0]).toMatchObject({ type: 'scattergl', x: [1], y: [2] });
    const pairs = calibrationFigure({ models: [{ label: 'm', pts_rms_mm: { mean: 0 }, e_cal_mm: { mean: 0 }, samples: [[0.16, 0.15], [0.18, 0.17]] }] });
    expect(pairs.data[0]).toMatchObject({ x: [0.16, 0.18], y: [0.15, 0.17] });
  });
  it('says when the correlation is undefined instead of showing a number', () => {
    const m = { label: 'm', pts_rms_mm: { mean: 0.2 }, e_cal_mm: { mean: 0.1 }, corr_pts_ecal: null, corr_pts_ecal_undefined: 'fewer than two (PTS RMS, E_cal) pairs' };
    expect(calibrationFigure({ models: [m] }).data[0].name).toBe('m (r undefined: fewer than two (PTS RMS, E_cal) pairs)');
    expect(correlationText(m)).toBe('undefined: fewer than two (PTS RMS, E_cal) pairs');
    expect(correlationText({ ...m, corr_pts_ecal: -0.01234, corr_pts_ecal_undefined: null })).toBe('-0.0123');
  });
});

describe('laparoscope figures (Figs 16–17)', () => {
  it('groups rows by collar and model, sorted by obscured', () => {
    const f = laparoscopeFigure([
      { collar: 'collar-flat', model: 'two', obscured: 1, rms_projected_error_mm: 0.6 },
      { collar: 'collar-flat', model: 'two', obscured: 0, rms_projected_error_mm: 0.5 },
      { collar: 'collar-bumpy', model: 'two', obscured: 0, rms_projected_error_mm: 0.7 },
    ]);
    expect(f.data).toHaveLength(2);
    expect(f.data[0]).toMatchObject({ x: [0, 1], y: [0.5, 0.6] });
    expect((f.data[1].line as { dash: string }).dash).toBe('dash');
  });
  it('reads the distance sweep in its row, series and shared-distance shapes', () => {
    const rows = parseDistanceSweep([
      { collar: 'flat', model: 'm', distance_mm: 20, rms_projected_error_mm: 2 },
      { collar: 'flat', model: 'm', distance_mm: 10, rms_projected_error_mm: 1 },
    ]);
    expect(rows).toEqual([{ name: 'flat — m', x: [10, 20], y: [1, 2] }]);
    const series = parseDistanceSweep([{ collar: 'bumpy', model: 'm', distances_mm: [0, 10], rms_projected_error_mm: [3, 4] }]);
    expect(series[0]).toEqual({ name: 'bumpy — m', x: [0, 10], y: [3, 4] });
    const shared = parseDistanceSweep({ distances_mm: [0, 5], rows: [{ collar: 'flat', model: 'm', obscured: 7, rms_projected_error_mm: [1, 2] }] });
    expect(shared[0]).toEqual({ name: 'flat — m — 7 obscured', x: [0, 5], y: [1, 2] });
    expect(parseDistanceSweep(undefined)).toEqual([]);
    expect(parseDistanceSweep('nonsense')).toEqual([]);
    expect(distanceSweepFigure(series).data).toHaveLength(1);
  });
});

describe('coefficientRows', () => {
  it('names each coefficient by its term', () => {
    const rows = coefficientRows(sys);
    expect(rows[3]).toEqual({ term: '1', x: -0.00046, y: -0.0029, z: -0.095 });
    expect(rows[7].term).toBe('φ²θ');
  });
});

describe('looSamples', () => {
  it("reads the server's loo_samples, or a samples array, and ignores a samples count", async () => {
    const { looSamples } = await import('../src/api/types');
    const s = [{ theta: 1, phi: 2, error: [0, 0, 0] as [number, number, number] }];
    expect(looSamples({ diagnostics: { samples: 92620, loo_samples: s } })).toBe(s);
    expect(looSamples({ diagnostics: { samples: s } })).toBe(s);
    expect(looSamples({ diagnostics: { samples: 10 } })).toBeUndefined();
    expect(looSamples({})).toBeUndefined();
  });
});
