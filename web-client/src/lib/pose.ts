// Poses as the real-time endpoints take them (docs/method.md §6: x = R·p + T,
// R row major) from what a person types: three Euler angles and a translation.
import type { Mat3, Vec3 } from '../api/types';

const RAD = Math.PI / 180;

/** The rotation about X by `a` degrees (and likewise Y, Z): right-handed, active. */
export function rotX(a: number): Mat3 {
  const c = Math.cos(a * RAD);
  const s = Math.sin(a * RAD);
  return [
    [1, 0, 0],
    [0, c, -s],
    [0, s, c],
  ];
}
export function rotY(a: number): Mat3 {
  const c = Math.cos(a * RAD);
  const s = Math.sin(a * RAD);
  return [
    [c, 0, s],
    [0, 1, 0],
    [-s, 0, c],
  ];
}
export function rotZ(a: number): Mat3 {
  const c = Math.cos(a * RAD);
  const s = Math.sin(a * RAD);
  return [
    [c, -s, 0],
    [s, c, 0],
    [0, 0, 1],
  ];
}

export function matMul(A: Mat3, B: Mat3): Mat3 {
  const row = (i: number): Vec3 => [0, 1, 2].map((j) => A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j]) as Vec3;
  return [row(0), row(1), row(2)];
}

/**
 * R = Rx(x)·Ry(y)·Rz(z), angles in degrees: applied to a tool vector, the
 * rotation about Z acts first, then Y, then X (intrinsic X–Y′–Z″, the
 * convention the Predict error panel states). Exact zeros where sin or cos
 * of a multiple of 90° leaves rounding dust, so (0, 0, 0) is the identity.
 */
export function eulerXyzToRotation(x: number, y: number, z: number): Mat3 {
  const R = matMul(matMul(rotX(x), rotY(y)), rotZ(z));
  return R.map((r) => r.map((v) => (Math.abs(v) < 1e-15 ? 0 : v))) as Mat3;
}

/** The angle (degrees) between the tool's z axis, R·ẑ, and the tracker's z axis. */
export function tiltDeg(R: Mat3): number {
  return Math.acos(Math.min(1, Math.max(-1, R[2][2]))) / RAD;
}

/** Marker ids typed as a list: separated by commas, semicolons or white space; blanks dropped. */
export function parseIdList(text: string): string[] {
  return text
    .split(/[\s,;]+/)
    .map((s) => s.trim())
    .filter(Boolean);
}
