// Rigid registration for drawing only (the server does the real work):
// Horn's closed-form quaternion method (J. Opt. Soc. Am. A 4(4), 1987), which
// maximises the same objective as the SVD method of docs/method.md §3.1, with a
// cyclic Jacobi eigen solver for the 4×4 symmetric matrix. Used to show the
// per-frame pointer tip spread of marker sessions.
import type { Mat3, SessionFrames, Tool, Vec3 } from '../api/types';

/** Eigen decomposition of a symmetric matrix: eigenvalues and eigenvectors as columns. */
export function jacobiEigen(a: number[][]): { values: number[]; vectors: number[][] } {
  const n = a.length;
  const A = a.map((r) => r.slice());
  const V: number[][] = Array.from({ length: n }, (_, i) => Array.from({ length: n }, (_, j) => (i === j ? 1 : 0)));
  for (let sweep = 0; sweep < 100; sweep++) {
    let off = 0;
    for (let p = 0; p < n; p++) for (let q = p + 1; q < n; q++) off += A[p][q] ** 2;
    if (off < 1e-30) break;
    for (let p = 0; p < n; p++)
      for (let q = p + 1; q < n; q++) {
        if (Math.abs(A[p][q]) < 1e-300) continue;
        const theta = (A[q][q] - A[p][p]) / (2 * A[p][q]);
        const t = Math.sign(theta || 1) / (Math.abs(theta) + Math.sqrt(theta * theta + 1));
        const c = 1 / Math.sqrt(t * t + 1);
        const s = t * c;
        for (let k = 0; k < n; k++) {
          const akp = A[k][p];
          const akq = A[k][q];
          A[k][p] = c * akp - s * akq;
          A[k][q] = s * akp + c * akq;
        }
        for (let k = 0; k < n; k++) {
          const apk = A[p][k];
          const aqk = A[q][k];
          A[p][k] = c * apk - s * aqk;
          A[q][k] = s * apk + c * aqk;
        }
        for (let k = 0; k < n; k++) {
          const vkp = V[k][p];
          const vkq = V[k][q];
          V[k][p] = c * vkp - s * vkq;
          V[k][q] = s * vkp + c * vkq;
        }
      }
  }
  return { values: A.map((r, i) => r[i]), vectors: V };
}

/** The rigid transform x ≈ R·p + T that best maps `p` (tool frame) onto `x` (tracker frame); null below 3 points. */
export function register(p: readonly Vec3[], x: readonly Vec3[]): { R: Mat3; T: Vec3 } | null {
  const n = p.length;
  if (n < 3 || x.length !== n) return null;
  const mean = (v: readonly Vec3[]): Vec3 => [0, 1, 2].map((k) => v.reduce((s, a) => s + a[k], 0) / n) as Vec3;
  const pm = mean(p);
  const xm = mean(x);
  const S = [0, 1, 2].map(() => [0, 0, 0]);
  for (let i = 0; i < n; i++)
    for (let a = 0; a < 3; a++) for (let b = 0; b < 3; b++) S[a][b] += (p[i][a] - pm[a]) * (x[i][b] - xm[b]);
  const [[xx, xy, xz], [yx, yy, yz], [zx, zy, zz]] = S;
  const N = [
    [xx + yy + zz, yz - zy, zx - xz, xy - yx],
    [yz - zy, xx - yy - zz, xy + yx, zx + xz],
    [zx - xz, xy + yx, -xx + yy - zz, yz + zy],
    [xy - yx, zx + xz, yz + zy, -xx - yy + zz],
  ];
  const { values, vectors } = jacobiEigen(N);
  const k = values.indexOf(Math.max(...values));
  const [w, qx, qy, qz] = vectors.map((r) => r[k]);
  const R: Mat3 = [
    [w * w + qx * qx - qy * qy - qz * qz, 2 * (qx * qy - w * qz), 2 * (qx * qz + w * qy)],
    [2 * (qx * qy + w * qz), w * w - qx * qx + qy * qy - qz * qz, 2 * (qy * qz - w * qx)],
    [2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), w * w - qx * qx - qy * qy + qz * qz],
  ];
  const T = [0, 1, 2].map((r) => xm[r] - (R[r][0] * pm[0] + R[r][1] * pm[1] + R[r][2] * pm[2])) as Vec3;
  return { R, T };
}

/**
 * Pointer tip spread |R_i p + T_i − q| of a marker session: each frame with
 * at least 3 seen markers is registered to the tool's geometry.
 */
export function markerTipSpread(frames: SessionFrames, tool: Tool, tip: Vec3, divot: Vec3): number[] {
  if (frames.kind !== 'markers') return [];
  const byId = new Map(tool.markers.map((m) => [m.id, m.position]));
  const geometry = frames.markers.map((id) => byId.get(id) ?? null);
  const out: number[] = [];
  for (const f of frames.frames) {
    const p: Vec3[] = [];
    const x: Vec3[] = [];
    f.positions.forEach((pos, i) => {
      const g = geometry[i];
      if (pos && g) {
        p.push(g);
        x.push(pos);
      }
    });
    const reg = register(p, x);
    if (!reg) continue;
    const { R, T } = reg;
    out.push(Math.hypot(...[0, 1, 2].map((r) => R[r][0] * tip[0] + R[r][1] * tip[1] + R[r][2] * tip[2] + T[r] - divot[r])));
  }
  return out;
}
