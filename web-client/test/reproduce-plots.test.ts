import { describe, expect, it } from 'vitest';
import {
  claimFigures,
  r4Summary,
  reproduceCalibrationPlot,
  reproduceDistancePlot,
  reproduceLaparoscopePlot,
  reproducePlots,
  reproduceVisibilityPlot,
} from '../src/lib/plots';

// A reproduce_paper result in the server's shape (core/src/sim/reproduce.rs), numbers made up.
const counts = Array.from({ length: 20 }, (_, i) => 22 - i);
const measured = counts.map((n) => (n === 22 ? 0 : 0.02 + 2.4 / n ** 1.6));
const corrected = counts.map((n) => (n === 22 ? 0 : 0.01 + 0.9 / n ** 1.6));
const sample = {
  quick: true,
  seed: 1,
  claims: [
    { id: 'R1', claim: 'r1', paper: '', measured: '', holds: true, figures: { sigma_true: { x: 0.023, y: 0.026, z: 0.11 } } },
    {
      id: 'R3',
      claim: 'r3',
      paper: 'Fig. 11',
      measured: '',
      holds: true,
      figures: {
        visible_counts: counts,
        measured_e_cal_mm: measured,
        models: [
          { label: 'two-component (truth)', e_cal_mm: counts.map((n) => 0.03 + 2.3 / n ** 1.6), rms_difference_to_measured_mm: 0.012 },
          { label: 'independent isotropic (eq. 3, FLE from FRE)', e_cal_mm: counts.map((n) => 0.01 + 0.5 / n ** 1.5), rms_difference_to_measured_mm: 0.061 },
        ],
        ratio_best_independent_to_two_component: 5.1,
      },
    },
    {
      id: 'R4',
      claim: 'r4',
      paper: 'Fig. 12',
      measured: '',
      holds: true,
      figures: { visible_counts: counts, measured_e_cal_mm: measured, corrected_e_cal_mm: corrected, visible_range: [3, 12], mean_measured_mm: 0.0533, mean_corrected_mm: 0.0285, drop_percent: 46.5 },
    },
    {
      id: 'R5',
      claim: 'r5',
      paper: 'Fig. 13',
      measured: '',
      holds: true,
      figures: {
        models: [
          { label: 'two-component', e_cal_mm: { mean: 0.16, median: 0.161, sd: 0.035 }, pts_rms_mm: { mean: 0.177, median: 0.177, sd: 0.011 }, corr_pts_ecal: 0.012 },
          { label: 'model-2', e_cal_mm: { mean: 0.07, median: 0.062, sd: 0.033 }, pts_rms_mm: { mean: 0.256, median: 0.257, sd: 0.016 }, corr_pts_ecal: -0.037 },
          { label: 'model-3', e_cal_mm: { mean: 0.034, median: 0.03, sd: 0.015 }, pts_rms_mm: { mean: 0.125, median: 0.125, sd: 0.007 }, corr_pts_ecal: -0.061 },
        ],
        ratio_two_component_to_model3: 4.7047,
        max_abs_corr: 0.0609,
        repeats: 150,
        poses: 100,
      },
    },
    {
      id: 'R6',
      claim: 'r6',
      paper: 'Fig. 16',
      measured: '',
      holds: true,
      figures: {
        // out of order on purpose: the plot sorts by obscured
        rows: [6, 5, 4, 3, 2, 1, 0].map((k) => ({ obscured: k, flat_two_component: 0.45 + 0.1 * k, bumpy_two_component: 0.5 + 0.7 * k, flat_independent: 0.67 + 0.05 * k, bumpy_independent: 0.67 + 0.05 * k })),
        gap_at_6_mm: 3.96,
        failures: [],
      },
    },
    {
      id: 'R7',
      claim: 'r7',
      paper: 'Fig. 17',
      measured: '',
      holds: false,
      figures: {
        points: Array.from({ length: 31 }, (_, d) => ({ distance_mm: d, flat: 0.146 + 0.002 * d, bumpy: 0.141 + 0.02 * d })),
        first_distance_flat_below_mm: 4,
        failing_distances_mm: [],
        within_15_percent_at_0: true,
      },
    },
  ],
};
const f = (id: string) => claimFigures(sample.claims, id);
const named = (fig: { data: Record<string, any>[] }, name: string) => fig.data.find((t) => t.name === name) as Record<string, any>;

describe('reproduce_paper figures', () => {
  it('draws one plot per figure of the paper, keyed for the data-testids', () => {
    expect(reproducePlots(sample.claims).map((p) => p.key)).toEqual(['r3', 'r5', 'r6', 'r7']);
  });

  it('R3/R4: measured, corrected and one line per model against the markers seen, R4 range shaded', () => {
    const p = reproduceVisibilityPlot(f('R3'), f('R4'))!;
    expect(p.figure.data.map((t) => t.name)).toEqual(['measured', 'corrected (R4)', 'two-component (truth)', 'independent isotropic (eq. 3, FLE from FRE)']);
    expect(named(p.figure, 'measured').x).toEqual(counts);
    expect(named(p.figure, 'measured').y).toEqual(measured);
    expect(named(p.figure, 'corrected (R4)').y).toEqual(corrected);
    expect(named(p.figure, 'two-component (truth)').y[19]).toBeCloseTo(0.03 + 2.3 / 3 ** 1.6, 12);
    expect((p.figure.layout.xaxis as any).range).toEqual([22.5, 2.5]); // 22 → 3 seen, left to right
    expect((p.figure.layout.shapes as any[])[0]).toMatchObject({ type: 'rect', x0: 2.5, x1: 12.5 });
    expect(p.caption).toContain('22 → 3 seen');
    expect(p.caption).toContain('3–12 seen');
    expect(p.caption).toContain('0.0533 mm measured, 0.0285 mm corrected, a drop of 46.5 %');
  });

  it("R4: reads the older server's mean_<lo>_to_<hi>_* keys", () => {
    const old = { corrected_e_cal_mm: corrected, drop_percent: 46.49, mean_3_to_8_corrected_mm: 0.0285, mean_3_to_8_measured_mm: 0.0533 };
    expect(r4Summary(old)).toEqual({ range: [3, 8], measured: 0.0533, corrected: 0.0285, drop: 46.49 });
    const p = reproduceVisibilityPlot(f('R3'), old)!;
    expect(p.caption).toContain('over 3–8 seen');
    expect(named(p.figure, 'corrected (R4)').x).toEqual(counts); // R3's counts when R4 has none
  });

  it('R3 without R4 has no corrected line and no R4 caption; neither draws nothing', () => {
    const p = reproduceVisibilityPlot(f('R3'), undefined)!;
    expect(p.figure.data.map((t) => t.name)).not.toContain('corrected (R4)');
    expect(p.caption).not.toContain('R4');
    expect(reproduceVisibilityPlot(undefined, undefined)).toBeNull();
    expect(reproduceVisibilityPlot({ visible_counts: 'x' }, undefined)).toBeNull();
  });

  it('R5: mean E_cal and PTS RMS per model with sd error bars; the ratio and max |corr| in the caption', () => {
    const p = reproduceCalibrationPlot(f('R5'))!;
    const [ecal, pts] = p.figure.data as Record<string, any>[];
    expect(ecal).toMatchObject({ type: 'bar', x: ['two-component', 'model-2', 'model-3'], y: [0.16, 0.07, 0.034] });
    expect(ecal.error_y.array).toEqual([0.035, 0.033, 0.015]);
    expect(pts.y).toEqual([0.177, 0.256, 0.125]);
    expect(p.figure.layout.barmode).toBe('group');
    expect(p.caption).toContain('4.7×');
    expect(p.caption).toContain('max |corr(PTS, E_cal)| 0.0609');
    expect(p.caption).toContain('150 simulated calibrations of 100 poses');
    expect(reproduceCalibrationPlot({ models: [], max_abs_corr: null })).toBeNull();
    expect(reproduceCalibrationPlot({ ...f('R5'), max_abs_corr: null })!.caption).toContain('max |corr(PTS, E_cal)| undefined');
  });

  it('R6: four lines against obscured IREDs, sorted, bumpy dashed; the gap at 6 in the caption', () => {
    const p = reproduceLaparoscopePlot(f('R6'))!;
    expect(p.figure.data.map((t) => t.name)).toEqual([
      'collar-flat — two-component',
      'collar-bumpy — two-component',
      'collar-flat — independent',
      'collar-bumpy — independent',
    ]);
    const bumpy = named(p.figure, 'collar-bumpy — two-component');
    expect(bumpy.x).toEqual([0, 1, 2, 3, 4, 5, 6]);
    expect(bumpy.y[6]).toBeCloseTo(0.5 + 4.2, 12);
    expect(bumpy.line.dash).toBe('dash');
    expect(p.caption).toContain('at 6 obscured IREDs: 3.96 mm');
    expect(p.caption).toContain('coincides with the flat one'); // the sample's independent lines are equal
    const rows = (f('R6')!.rows as Record<string, number>[]).map((r) => ({ ...r, bumpy_independent: r.flat_independent * 1.05 }));
    expect(reproduceLaparoscopePlot({ ...f('R6'), rows })!.caption).not.toContain('coincides');
    expect(reproduceLaparoscopePlot({ rows: [{ obscured: 0 }] })).toBeNull();
  });

  it('R7: flat and bumpy against the distance, the first distance flat is below marked', () => {
    const p = reproduceDistancePlot(f('R7'))!;
    expect(p.figure.data).toHaveLength(2);
    const [flat, bumpy] = p.figure.data as Record<string, any>[];
    expect(flat.x).toHaveLength(31);
    expect(flat.x[30]).toBe(30);
    expect(bumpy.y[10]).toBeCloseTo(0.141 + 0.2, 12);
    expect((p.figure.layout.shapes as any[])[0]).toMatchObject({ type: 'line', x0: 4, x1: 4 });
    expect((p.figure.layout.xaxis as any).title.text).toContain('centroid of the IREDs seen');
    expect(p.caption).toContain('Flat below bumpy first at 4 mm');
    expect(p.caption).toContain('within 15 % of flat');
  });

  it("R7: without within_15_percent_at_0 (an older server) or a crossing, the caption says only what it has", () => {
    const { within_15_percent_at_0: _w, ...old } = f('R7')!;
    expect(reproduceDistancePlot(old)!.caption).not.toContain('15 %');
    const none = reproduceDistancePlot({ ...old, first_distance_flat_below_mm: null })!;
    expect(none.caption).toContain('at no distance');
    expect(none.figure.layout.shapes).toBeUndefined();
  });

  it('skips every plot whose claim or figures are missing', () => {
    const partial = sample.claims.filter((c) => c.id !== 'R5' && c.id !== 'R6').map((c) => (c.id === 'R7' ? { ...c, figures: null } : c));
    expect(reproducePlots(partial).map((p) => p.key)).toEqual(['r3']);
    expect(reproducePlots(undefined)).toEqual([]);
    expect(reproducePlots([{ id: 'R3', figures: 'not an object' }])).toEqual([]);
  });
});
