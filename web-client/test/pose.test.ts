import { describe, expect, it } from 'vitest';
import type { Mat3 } from '../src/api/types';
import { eulerXyzToRotation, matMul, parseIdList, rotX, rotY, rotZ, tiltDeg } from '../src/lib/pose';

const close = (A: number[][], B: number[][], tol = 1e-12) => A.forEach((r, i) => r.forEach((v, j) => expect(Math.abs(v - B[i][j])).toBeLessThan(tol)));
const transpose = (A: Mat3): Mat3 => [0, 1, 2].map((j) => A.map((r) => r[j])) as Mat3;
const det = (A: Mat3) =>
  A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1]) - A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0]) + A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]);
const I: Mat3 = [
  [1, 0, 0],
  [0, 1, 0],
  [0, 0, 1],
];

describe('eulerXyzToRotation', () => {
  it('is the identity at (0, 0, 0), with exact zeros', () => {
    expect(eulerXyzToRotation(0, 0, 0)).toEqual(I);
  });
  it('turns right-handed about each axis', () => {
    // +90° about Z takes x̂ to ŷ; about X takes ŷ to ẑ; about Y takes ẑ to x̂.
    expect(eulerXyzToRotation(0, 0, 90).map((r) => r[0])).toEqual([0, 1, 0]);
    expect(eulerXyzToRotation(90, 0, 0).map((r) => r[1])).toEqual([0, 0, 1]);
    expect(eulerXyzToRotation(0, 90, 0).map((r) => r[2])).toEqual([1, 0, 0]);
  });
  it('is Rx·Ry·Rz (Z applied to the tool first)', () => {
    const R = eulerXyzToRotation(-70, 10, 15);
    close(R, matMul(matMul(rotX(-70), rotY(10)), rotZ(15)));
    // Not the other order.
    expect(Math.abs(R[0][2] - matMul(matMul(rotZ(15), rotY(10)), rotX(-70))[0][2])).toBeGreaterThan(1e-3);
  });
  it('is a proper rotation', () => {
    for (const [x, y, z] of [[-70, 0, 15], [-20, 10, 15], [123, -45, 300], [0, 89.9, 0]]) {
      const R = eulerXyzToRotation(x, y, z);
      close(matMul(R, transpose(R)), I, 1e-14);
      expect(Math.abs(det(R) - 1)).toBeLessThan(1e-14);
    }
  });
  it('tilts the pointer by the X angle: its normal at φ = 70° for (−70, 0, 15)', () => {
    const R = eulerXyzToRotation(-70, 0, 15);
    expect(tiltDeg(R)).toBeCloseTo(70, 12);
    // R·ẑ = (0, sin 70°, cos 70°): φ = atan2(y, z) = 70°, θ = 0.
    close([R.map((r) => r[2])], [[0, Math.sin((70 * Math.PI) / 180), Math.cos((70 * Math.PI) / 180)]]);
    expect(tiltDeg(eulerXyzToRotation(-20, 10, 15))).toBeLessThan(60);
  });
});

describe('parseIdList', () => {
  it('splits on commas, semicolons and spaces', () => {
    expect(parseIdList(' P1, P2;P3  P4\n')).toEqual(['P1', 'P2', 'P3', 'P4']);
    expect(parseIdList('  ')).toEqual([]);
  });
});
