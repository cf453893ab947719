import { describe, expect, it } from 'vitest';
import type { Mat3, Tool, Vec3 } from '../src/api/types';
import { jacobiEigen, markerTipSpread, register } from '../src/lib/registration';

const apply = (R: Mat3, T: Vec3, p: Vec3): Vec3 => [0, 1, 2].map((r) => R[r][0] * p[0] + R[r][1] * p[1] + R[r][2] * p[2] + T[r]) as Vec3;
function rotation(ax: number, ay: number, az: number): Mat3 {
  const [cx, sx, cy, sy, cz, sz] = [Math.cos(ax), Math.sin(ax), Math.cos(ay), Math.sin(ay), Math.cos(az), Math.sin(az)];
  const Rx = [[1, 0, 0], [0, cx, -sx], [0, sx, cx]];
  const Ry = [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]];
  const Rz = [[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]];
  const mul = (A: number[][], B: number[][]) => A.map((r) => [0, 1, 2].map((j) => r[0] * B[0][j] + r[1] * B[1][j] + r[2] * B[2][j]));
  return mul(mul(Rx, Ry), Rz) as Mat3;
}
const pointer: Vec3[] = [[-30, 40, 0], [30, 40, 0], [-20, 0, 0], [20, 0, 0], [-10, -40, 0], [10, -40, 0]];

describe('jacobiEigen', () => {
  it('diagonalises a symmetric matrix', () => {
    const A = [[4, 1, 0.5, 0], [1, 3, 0, 0.2], [0.5, 0, 2, 0.1], [0, 0.2, 0.1, 1]];
    const { values, vectors } = jacobiEigen(A);
    for (let k = 0; k < 4; k++) {
      const v = vectors.map((r) => r[k]);
      const Av = A.map((r) => r.reduce((s, a, j) => s + a * v[j], 0));
      Av.forEach((x, i) => expect(x).toBeCloseTo(values[k] * v[i], 10));
    }
  });
});

describe('register (Horn)', () => {
  it('recovers a rotation and translation, including large and planar cases', () => {
    for (const [ax, ay, az] of [[0.3, -0.5, 1.2], [Math.PI, 0, 0], [0, 0, 0], [2.9, -1.4, -3.0]]) {
      const R = rotation(ax, ay, az);
      const T: Vec3 = [-235, -140, -2206];
      const x = pointer.map((p) => apply(R, T, p));
      const reg = register(pointer, x)!;
      reg.R.forEach((row, i) => row.forEach((v, j) => expect(v).toBeCloseTo(R[i][j], 9)));
      reg.T.forEach((v, i) => expect(v).toBeCloseTo(T[i], 6));
    }
  });
  it('refuses fewer than 3 points', () => {
    expect(register(pointer.slice(0, 2), pointer.slice(0, 2))).toBeNull();
  });
});

describe('markerTipSpread', () => {
  it('is zero for exact marker frames about a divot, and skips frames with < 3 markers seen', () => {
    const tool: Tool = { name: 'p', markers: pointer.map((position, i) => ({ id: `P${i + 1}`, position })), tip: [0, -130, 0] };
    const q: Vec3 = [-235, -140, -2206];
    const frames = [0, 0.2, 0.4].map((a, k) => {
      const R = rotation(a, -a / 2, 0.1);
      const T = [0, 1, 2].map((r) => q[r] - apply(R, [0, 0, 0], tool.tip as Vec3)[r]) as Vec3;
      const positions: (Vec3 | null)[] = pointer.map((p) => apply(R, T, p));
      if (k === 2) positions.splice(0, 4, null, null, null, null);
      return { t: k / 30, positions };
    });
    const pts = markerTipSpread({ kind: 'markers', markers: tool.markers.map((m) => m.id), frames }, tool, tool.tip as Vec3, q);
    expect(pts).toHaveLength(2);
    pts.forEach((v) => expect(v).toBeLessThan(1e-9));
  });
});
