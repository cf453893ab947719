// The error model's mathematics the client needs for drawing: named terms,
// evaluation of the systematic function f(θ, φ) (docs/method.md §3.6, §4),
// and σ ellipses of the random part (Fig. 6).
import type { PolyTerm, Systematic, Vec3 } from '../api/types';

const SUP: Record<string, string> = { '2': '²', '3': '³', '4': '⁴', '5': '⁵' };

/** A term's name as the paper writes it: `1`, `θ`, `φ²`, `φ²θ`, `φθ²`. */
export function termName(t: PolyTerm): string {
  const part = (sym: string, p: number) => (p <= 0 ? '' : p === 1 ? sym : sym + (SUP[String(p)] ?? `^${p}`));
  const s = part('φ', t.phi) + part('θ', t.theta);
  return s || '1';
}

/** f(θ, φ) in mm per tracker axis; angles in degrees. */
export function evalSystematic(sys: Systematic, theta: number, phi: number): Vec3 {
  const out: Vec3 = [0, 0, 0];
  sys.terms.forEach((t, i) => {
    const v = Math.pow(theta, t.theta) * Math.pow(phi, t.phi);
    out[0] += (sys.coefficients.x[i] ?? 0) * v;
    out[1] += (sys.coefficients.y[i] ?? 0) * v;
    out[2] += (sys.coefficients.z[i] ?? 0) * v;
  });
  return out;
}

/** `n` evenly spaced values from a to b inclusive. */
export function linspace(a: number, b: number, n: number): number[] {
  if (n <= 1) return [a];
  return Array.from({ length: n }, (_, i) => a + ((b - a) * i) / (n - 1));
}

/** The σ along each tracker axis of a 3×3 covariance. */
export function sigmas(cov: readonly (readonly number[])[]): Vec3 {
  return [Math.sqrt(Math.max(0, cov[0][0])), Math.sqrt(Math.max(0, cov[1][1])), Math.sqrt(Math.max(0, cov[2][2]))];
}

/**
 * The k-σ ellipse of the 2×2 marginal (axes i, j) of a covariance, as a
 * closed polyline of `n` + 1 points (closed-form eigen decomposition).
 */
export function covarianceEllipse(cov: readonly (readonly number[])[], i: number, j: number, k = 1, n = 72): { x: number[]; y: number[] } {
  const a = cov[i][i];
  const b = cov[i][j];
  const d = cov[j][j];
  const tr = a + d;
  const disc = Math.sqrt(Math.max(0, ((a - d) / 2) ** 2 + b * b));
  const l1 = Math.max(0, tr / 2 + disc);
  const l2 = Math.max(0, tr / 2 - disc);
  // Angle of the major axis.
  const ang = Math.abs(b) < 1e-300 ? (a >= d ? 0 : Math.PI / 2) : Math.atan2(l1 - a, b);
  const ca = Math.cos(ang);
  const sa = Math.sin(ang);
  const r1 = k * Math.sqrt(l1);
  const r2 = k * Math.sqrt(l2);
  const x: number[] = [];
  const y: number[] = [];
  for (let s = 0; s <= n; s++) {
    const t = (2 * Math.PI * s) / n;
    const u = r1 * Math.cos(t);
    const v = r2 * Math.sin(t);
    x.push(u * ca - v * sa);
    y.push(u * sa + v * ca);
  }
  return { x, y };
}

/** Evenly picks at most `max` items (keeps figures responsive for big sample sets). */
export function subsample<T>(items: readonly T[], max: number): T[] {
  if (items.length <= max) return items.slice();
  const step = items.length / max;
  return Array.from({ length: max }, (_, i) => items[Math.floor(i * step)]);
}

/** Mean of `ys` in bins of `width` along `xs` (bins with fewer than `minCount` values dropped). */
export function binnedMeans(xs: readonly number[], ys: readonly number[], width: number, minCount = 5): { x: number[]; y: number[] } {
  const bins = new Map<number, { s: number; n: number }>();
  xs.forEach((x, i) => {
    if (!Number.isFinite(x) || !Number.isFinite(ys[i])) return;
    const k = Math.floor(x / width);
    const b = bins.get(k) ?? { s: 0, n: 0 };
    b.s += ys[i];
    b.n += 1;
    bins.set(k, b);
  });
  const keys = [...bins.keys()].filter((k) => bins.get(k)!.n >= minCount).sort((a, b) => a - b);
  return { x: keys.map((k) => (k + 0.5) * width), y: keys.map((k) => bins.get(k)!.s / bins.get(k)!.n) };
}
