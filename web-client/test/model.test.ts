import { describe, expect, it } from 'vitest';
import table3 from '../../reference/table3-model.json';
import type { Mat3, Systematic } from '../src/api/types';
import { binnedMeans, covarianceEllipse, evalSystematic, linspace, sigmas, subsample, termName } from '../src/lib/model';

const sys = table3.systematic as Systematic;

describe('terms', () => {
  it('names the terms as the paper writes them', () => {
    expect(sys.terms.map(termName)).toEqual(['φ³', 'φ²', 'φ', '1', 'θ³', 'θ²', 'θ', 'φ²θ', 'φθ', 'φθ²']);
  });
});

describe('evalSystematic', () => {
  it('is the constant at θ = φ = 0', () => {
    expect(evalSystematic(sys, 0, 0)).toEqual([-0.00046, -0.0029, -0.095]);
  });
  it('reproduces the paper Table 4 mean absolute error (docs/method.md §4)', () => {
    const g = linspace(-59.75, 59.75, 240); // cell midpoints
    const sum = [0, 0, 0];
    for (const t of g) for (const p of g) evalSystematic(sys, t, p).forEach((v, k) => (sum[k] += Math.abs(v)));
    const mean = sum.map((s) => s / g.length ** 2);
    // Within 5 % of docs/method.md's 0.0407, 0.0431, 0.1337 mm (the grid differs); a wrong term order is off by orders of magnitude.
    [0.0407, 0.0431, 0.1337].forEach((ref, k) => expect(Math.abs(mean[k] / ref - 1)).toBeLessThan(0.05));
  });
});

describe('covariance ellipses', () => {
  const cov = table3.random.covariance as Mat3;
  it('has the σ of each axis', () => {
    const s = sigmas(cov);
    expect(s[0]).toBeCloseTo(0.023, 6);
    expect(s[2]).toBeCloseTo(0.11, 6);
  });
  it('spans ±σ along the axes of a diagonal covariance', () => {
    const e = covarianceEllipse(cov, 0, 2);
    expect(Math.max(...e.x)).toBeCloseTo(0.023, 6);
    expect(Math.max(...e.y)).toBeCloseTo(0.11, 3);
    expect(e.x).toHaveLength(73);
  });
  it('follows a correlated covariance: every point at Mahalanobis distance 1', () => {
    const c: Mat3 = [
      [4, 1.5, 0],
      [1.5, 1, 0],
      [0, 0, 1],
    ];
    const e = covarianceEllipse(c, 0, 1);
    const det = 4 * 1 - 1.5 * 1.5;
    e.x.forEach((x, i) => {
      const y = e.y[i];
      const d2 = (1 * x * x - 2 * 1.5 * x * y + 4 * y * y) / det;
      expect(d2).toBeCloseTo(1, 9);
    });
  });
});

describe('helpers', () => {
  it('binnedMeans', () => {
    const b = binnedMeans([0, 1, 2, 5, 6, 7, 20], [1, 2, 3, 10, 20, 30, 99], 5, 2);
    expect(b).toEqual({ x: [2.5, 7.5], y: [2, 20] });
  });
  it('linspace and subsample', () => {
    expect(linspace(-1, 1, 5)).toEqual([-1, -0.5, 0, 0.5, 1]);
    expect(subsample([1, 2, 3, 4, 5, 6], 3)).toEqual([1, 3, 5]);
    expect(subsample([1, 2], 3)).toEqual([1, 2]);
  });
});
