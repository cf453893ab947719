#!/usr/bin/env node
// A tiny stand-in for the trackerr server: serves dist/ at `/` and canned,
// docs/api.md-shaped answers under /api/v1, in memory. For developing and
// end-to-end testing the web client while the real routes are being built.
//
//   node e2e/mock-server.mjs [--port 0] [--token SECRET]
//
// Prints `listening on http://ADDR` once ready (as the real server does).
// With --token, every API call needs `Authorization: Bearer SECRET`.
// Pivot calibrations of pose sessions are really solved (least squares, with
// RANSAC or iterative rejection when asked; the predicted error is canned),
// and so are spin calibrations (the shaft axis from the mean rotation);
// the other job kinds answer plausible, fixed results. POST /predict checks
// its body as the server does and answers a canned prediction whose clamped
// markers are every visible one once the tool tilts more than 60°;
// POST /trackers/{t}/correct (a reported pose) answers a plausible correction
// under the tracker's active model with the same clamping rule.
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const dist = path.resolve(here, '..', 'dist');
const reference = path.resolve(here, '..', '..', 'reference');
const args = process.argv.slice(2);
const opt = (name, def) => {
  const i = args.indexOf(`--${name}`);
  return i >= 0 ? args[i + 1] : def;
};
const port = Number(opt('port', process.env.PORT ?? 0));
const token = opt('token', process.env.MOCK_TOKEN ?? '');

// ---------- state ----------
const now = () => new Date().toISOString();
const trackers = new Map();
const tools = new Map();
const sessions = new Map();
const models = new Map();
const jobs = new Map();
let nextSession = 1;
let nextModel = 1;
let nextJob = 1;

for (const f of fs.readdirSync(path.join(reference, 'bodies'))) {
  const t = JSON.parse(fs.readFileSync(path.join(reference, 'bodies', f), 'utf8'));
  tools.set(t.name, t);
}
const table3 = JSON.parse(fs.readFileSync(path.join(reference, 'table3-model.json'), 'utf8'));

// ---------- helpers ----------
const problem = (res, status, title, detail, errors) => {
  const body = { type: `urn:trackerr:problem:${title.toLowerCase().replace(/\W+/g, '-')}`, title, status, detail };
  if (errors?.length) body.errors = errors;
  res.writeHead(status, { 'Content-Type': 'application/problem+json' });
  res.end(JSON.stringify(body));
};
const json = (res, status, body, headers = {}) => {
  res.writeHead(status, { 'Content-Type': 'application/json', ...headers });
  res.end(JSON.stringify(body));
};
const readBody = (req) =>
  new Promise((resolve, reject) => {
    const chunks = [];
    req.on('data', (c) => chunks.push(c));
    req.on('end', () => resolve(Buffer.concat(chunks)));
    req.on('error', reject);
  });
const parseJson = (buf) => {
  try {
    return JSON.parse(buf.toString('utf8'));
  } catch {
    return undefined;
  }
};
const NAME = /^[A-Za-z0-9._-]{1,64}$/;
const stat = (xs) => {
  const v = xs.filter(Number.isFinite);
  if (!v.length) return null;
  const mean = v.reduce((a, b) => a + b, 0) / v.length;
  const sd = Math.sqrt(v.reduce((a, b) => a + (b - mean) ** 2, 0) / Math.max(1, v.length - 1));
  return { min: Math.min(...v), max: Math.max(...v), mean, sd: v.length > 1 ? sd : null, count: v.length };
};
// A small deterministic generator for canned noise.
let seed = 12345;
const rand = () => ((seed = (seed * 1103515245 + 12345) % 2147483648) / 2147483648);
const gauss = () => Math.sqrt(-2 * Math.log(rand() + 1e-12)) * Math.cos(2 * Math.PI * rand());

// ---------- sessions ----------
function parseCsvPoses(text) {
  const lines = text.split(/\r?\n/).filter((l) => l.trim());
  const header = lines[0].split(',').map((s) => s.trim());
  const need = ['frame', 'time', ...Array.from({ length: 16 }, (_, i) => `m${Math.floor(i / 4)}${i % 4}`)];
  const missing = need.filter((c) => !header.includes(c));
  if (missing.length) throw { status: 400, errors: [{ field: 'header', message: `missing columns: ${missing.join(', ')}` }] };
  const frames = [];
  lines.slice(1).forEach((l, i) => {
    const cells = l.split(',');
    if (cells.length !== header.length) throw { status: 422, errors: [{ field: `row ${i + 2}`, message: `${cells.length} cells, the header has ${header.length}` }] };
    const v = Object.fromEntries(header.map((h, k) => [h, Number(cells[k])]));
    for (const c of need) if (!Number.isFinite(v[c])) throw { status: 422, errors: [{ field: `row ${i + 2}, column ${c}`, message: 'not a finite number' }] };
    frames.push({ t: v.time, matrix: [0, 1, 2, 3].map((r) => [0, 1, 2, 3].map((c) => v[`m${r}${c}`])) });
  });
  if (!frames.length) throw { status: 422, errors: [{ field: 'frames', message: 'no frames' }] };
  return { kind: 'poses', frames };
}

function sessionStats(frames) {
  const T = frames.frames.map((f) => f.matrix.slice(0, 3).map((r) => r[3]));
  const speed = T.slice(1).map((t, i) => {
    const dt = frames.frames[i + 1].t - frames.frames[i].t || 1 / 30;
    return Math.hypot(t[0] - T[i][0], t[1] - T[i][1], t[2] - T[i][2]) / dt;
  });
  const normals = frames.frames.map((f) => [f.matrix[0][2], f.matrix[1][2], f.matrix[2][2]]);
  return {
    x: stat(T.map((t) => t[0])),
    y: stat(T.map((t) => t[1])),
    z: stat(T.map((t) => t[2])),
    theta: stat(normals.map((n) => (Math.atan2(n[0], n[2]) * 180) / Math.PI)),
    phi: stat(normals.map((n) => (Math.atan2(n[1], n[2]) * 180) / Math.PI)),
    speed: stat(speed),
  };
}

// ---------- pivot calibration (least squares by normal equations; fine for a mock) ----------
function solve(A, b) {
  const n = b.length;
  const M = A.map((r, i) => [...r, b[i]]);
  for (let c = 0; c < n; c++) {
    let p = c;
    for (let r = c + 1; r < n; r++) if (Math.abs(M[r][c]) > Math.abs(M[p][c])) p = r;
    [M[c], M[p]] = [M[p], M[c]];
    if (Math.abs(M[c][c]) < 1e-12) throw new Error('the pivot system is singular: too little rotation');
    for (let r = 0; r < n; r++) {
      if (r === c) continue;
      const f = M[r][c] / M[c][c];
      for (let k = c; k <= n; k++) M[r][k] -= f * M[c][k];
    }
  }
  return M.map((r, i) => r[n] / r[i]);
}
/** The eq. 7 least squares of the poses `use`: tip (tool frame), divot (tracker frame). */
function pivotSolve(poses, use) {
  const AtA = Array.from({ length: 6 }, () => Array(6).fill(0));
  const Atb = Array(6).fill(0);
  for (const i of use) {
    const m = poses[i].matrix;
    for (let r = 0; r < 3; r++) {
      const row = [m[r][0], m[r][1], m[r][2], r === 0 ? -1 : 0, r === 1 ? -1 : 0, r === 2 ? -1 : 0];
      const rhs = -m[r][3];
      for (let k = 0; k < 6; k++) {
        Atb[k] += row[k] * rhs;
        for (let j = 0; j < 6; j++) AtA[k][j] += row[k] * row[j];
      }
    }
  }
  const x = solve(AtA, Atb);
  return { tip: x.slice(0, 3), divot: x.slice(3) };
}
const residualsOf = (poses, { tip, divot }) =>
  poses.map((f) => Math.hypot(...[0, 1, 2].map((r) => f.matrix[r][0] * tip[0] + f.matrix[r][1] * tip[1] + f.matrix[r][2] * tip[2] + f.matrix[r][3] - divot[r])));
const rmsOf = (v) => Math.sqrt(v.reduce((a, b) => a + b * b, 0) / Math.max(1, v.length));
const RANSAC_DEFAULTS = { iterations: 10, threshold_mm: 4, consensus: 0.25, seed: 0, early_exit: false };
const ITERATIVE_DEFAULTS = { k_sigma: 3, max_iterations: 100 };

/** Eigenvalues of a symmetric 3×3, descending (the trigonometric closed form). */
function eig3(A) {
  const p1 = A[0][1] ** 2 + A[0][2] ** 2 + A[1][2] ** 2;
  const q = (A[0][0] + A[1][1] + A[2][2]) / 3;
  if (p1 < 1e-30) return [A[0][0], A[1][1], A[2][2]].sort((a, b) => b - a);
  const p = Math.sqrt(((A[0][0] - q) ** 2 + (A[1][1] - q) ** 2 + (A[2][2] - q) ** 2 + 2 * p1) / 6);
  const B = A.map((r, i) => r.map((v, j) => (v - (i === j ? q : 0)) / p));
  const det = B[0][0] * (B[1][1] * B[2][2] - B[1][2] * B[2][1]) - B[0][1] * (B[1][0] * B[2][2] - B[1][2] * B[2][0]) + B[0][2] * (B[1][0] * B[2][1] - B[1][1] * B[2][0]);
  const phi = Math.acos(Math.min(1, Math.max(-1, det / 2))) / 3;
  const e1 = q + 2 * p * Math.cos(phi);
  const e3 = q + 2 * p * Math.cos(phi + (2 * Math.PI) / 3);
  return [e1, 3 * q - e1 - e3, e3];
}

/** RMS rotation about the first pose along the principal axes of the rotation vectors (small-angle), degrees. */
function motionOf(poses) {
  const R0 = poses[0].matrix;
  const vs = poses.map((f) => {
    // R0ᵀ R_i as a rotation vector.
    const M = [0, 1, 2].map((i) => [0, 1, 2].map((j) => R0[0][i] * f.matrix[0][j] + R0[1][i] * f.matrix[1][j] + R0[2][i] * f.matrix[2][j]));
    const angle = Math.acos(Math.min(1, Math.max(-1, (M[0][0] + M[1][1] + M[2][2] - 1) / 2)));
    const s = angle < 1e-9 ? 0.5 : angle / (2 * Math.sin(angle));
    return [(M[2][1] - M[1][2]) * s, (M[0][2] - M[2][0]) * s, (M[1][0] - M[0][1]) * s];
  });
  const mean = [0, 1, 2].map((k) => vs.reduce((a, v) => a + v[k], 0) / vs.length);
  const C = [0, 1, 2].map((i) => [0, 1, 2].map((j) => vs.reduce((a, v) => a + (v[i] - mean[i]) * (v[j] - mean[j]), 0) / vs.length));
  const spread = eig3(C).map((l) => (Math.sqrt(Math.max(0, l)) * 180) / Math.PI);
  return { rotation_spread_deg: spread, swing_deg: spread[1], min_swing_deg: 5, rank: spread[1] >= 0.01 ? 6 : 5 };
}

/**
 * A pivot calibration of a pose session by `params.method` (mock versions:
 * `sphere` is solved as `algebraic`; RANSAC and the iterative rejection
 * follow the server's rules in outline), with the result fields of
 * PivotCalibrationResult.
 */
function pivot(frames, params = {}, meta = {}) {
  const poses = frames.frames;
  const all = poses.map((_, i) => i);
  const method = params.method ?? 'algebraic';
  let use = all;
  let iterations = 1;
  let fit = pivotSolve(poses, all);
  const warnings = [];
  if (method === 'ransac') {
    const s = { ...RANSAC_DEFAULTS, ...(params.ransac ?? {}) };
    let seed = (s.seed % 2147483646) + 1;
    const rnd = () => (seed = (seed * 16807) % 2147483647) / 2147483647;
    let best = null;
    iterations = 0;
    for (let k = 0; k < s.iterations; k++) {
      iterations++;
      const pick = new Set();
      while (pick.size < 3) pick.add(Math.floor(rnd() * poses.length));
      let model;
      try {
        model = pivotSolve(poses, [...pick]);
      } catch {
        continue;
      }
      const inl = residualsOf(poses, model).flatMap((d, i) => (d < s.threshold_mm ? [i] : []));
      if (inl.length / poses.length > s.consensus && (!best || inl.length > best.length)) best = inl;
      if (best && s.early_exit) break;
    }
    if (!best) throw new Error('RANSAC found no model with consensus: raise threshold_mm or iterations');
    use = best;
    fit = pivotSolve(poses, use);
  } else if (method === 'iterative') {
    const s = { ...ITERATIVE_DEFAULTS, ...(params.iterative ?? {}) };
    iterations = 0;
    for (let k = 0; k < s.max_iterations; k++) {
      iterations++;
      fit = pivotSolve(poses, use);
      const d = residualsOf(poses, fit);
      const mean = use.reduce((a, i) => a + d[i], 0) / use.length;
      const sd = Math.sqrt(use.reduce((a, i) => a + (d[i] - mean) ** 2, 0) / use.length);
      const next = all.filter((i) => d[i] - mean < s.k_sigma * sd || sd === 0);
      if (next.length === use.length || next.length < 3) break;
      use = next;
      if (k === s.max_iterations - 1) warnings.push(`stopped at the iteration cap (${s.max_iterations} solves)`);
    }
    fit = pivotSolve(poses, use);
  }
  const residuals = residualsOf(poses, fit);
  const inSet = new Set(use);
  const outliers = all.filter((i) => !inSet.has(i));
  const pts = use.map((i) => residuals[i]);
  const rms = rmsOf(pts);
  const s2 = (rms * rms * pts.length) / Math.max(1, 3 * pts.length - 6);
  const cov = [0, 1, 2].map((i) => [0, 1, 2].map((j) => (i === j ? s2 * 0.05 : 0)));
  if (outliers.length) warnings.push(`${outliers.length} of ${poses.length} poses left out as outliers`);
  const result = {
    method,
    ...(method === 'ransac' ? { ransac: { ...RANSAC_DEFAULTS, ...(params.ransac ?? {}) } } : {}),
    ...(method === 'iterative' ? { iterative: { ...ITERATIVE_DEFAULTS, ...(params.iterative ?? {}) } } : {}),
    tip: fit.tip,
    divot: fit.divot,
    residuals_mm: residuals,
    inliers: use,
    outliers,
    iterations,
    motion: motionOf(poses),
    pts_rms_mm: rms,
    pts_mean_mm: pts.reduce((a, b) => a + b, 0) / pts.length,
    pts_max_mm: Math.max(...pts),
    component_rms_mm: rms / Math.sqrt(3),
    condition_number: 42.0,
    tip_covariance_mm2: cov,
    frames_used: use.length,
    warnings,
  };
  // The predicted error: canned figures from the tracker's active model, as the server's shape.
  const tracker = trackers.get(String(meta.tracker));
  const model = tracker?.active_model_id != null ? models.get(tracker.active_model_id) : null;
  if (!model) {
    result.predicted_error_unavailable = `tracker ${meta.tracker ?? '?'} has no active error model`;
  } else {
    const residualRms = Math.sqrt(cov[0][0] + cov[1][1] + cov[2][2]);
    const c = model.model?.random?.covariance ?? [[1e-3, 0, 0], [0, 1e-3, 0], [0, 0, 1e-2]];
    const pcov = c.map((row) => row.map((v) => (v * 40) / use.length));
    const bias = [0.01, -0.02, 0.05];
    const prms = Math.sqrt(bias.reduce((a, b) => a + b * b, 0) + pcov[0][0] + pcov[1][1] + pcov[2][2]);
    result.predicted_error = {
      tracker: tracker.name,
      model_id: model.id,
      bias_mm: bias,
      covariance_mm2: pcov,
      rms_mm: prms,
      residual_rms_mm: residualRms,
      understatement: prms / residualRms,
      summary: `The model predicts an RMS tip error of ${prms.toFixed(3)} mm; the residuals suggest ${residualRms.toFixed(3)} mm (${(prms / residualRms).toFixed(1)}× less).`,
      ...(params.predict_samples
        ? { monte_carlo: { samples: params.predict_samples, seed: params.predict_seed ?? 0, bias_mm: bias.map((b) => b * 1.02), covariance_mm2: pcov.map((r) => r.map((v) => v * 1.05)), rms_mm: prms * 1.03 } }
        : {}),
    };
  }
  return result;
}

// ---------- spin calibration: the shaft axis of a tool spun about it ----------
const dot = (u, v) => u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
const cross = (u, v) => [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
const normed = (v) => {
  const n = Math.hypot(...v);
  return v.map((x) => x / n);
};
const rotOf = (f) => f.matrix.slice(0, 3).map((r) => r.slice(0, 3));
/** Rᵀ v and R v of a 3×3. */
const tMul = (R, v) => [0, 1, 2].map((j) => R[0][j] * v[0] + R[1][j] * v[1] + R[2][j] * v[2]);
const mulV = (R, v) => R.map((r) => dot(r, v));
const rad2deg = 180 / Math.PI;

/**
 * The axis as the server defines it: the eigenvector of R̄ᵀR̄ (R̄ the mean
 * rotation) with the largest eigenvalue, by power iteration (the other two
 * eigenvalues are cos²-small for any real spin); with a tip, pointing from
 * the tip towards the tool origin. The rest of the figures follow the
 * result's definitions in outline.
 */
function spin(frames, params, tool) {
  const poses = frames.frames;
  if (poses.length < 3) throw new Error('at least 3 poses');
  const Rs = poses.map(rotOf);
  const Rm = [0, 1, 2].map((i) => [0, 1, 2].map((j) => Rs.reduce((a, R) => a + R[i][j], 0) / Rs.length));
  const M = [0, 1, 2].map((i) => [0, 1, 2].map((j) => Rm[0][i] * Rm[0][j] + Rm[1][i] * Rm[1][j] + Rm[2][i] * Rm[2][j]));
  const ev = eig3(M);
  if (ev[0] - ev[1] < 1e-9) throw new Error('the poses do not spin about one axis: too little rotation');
  let a = normed([1, 0.7, 0.3]);
  for (let k = 0; k < 2000; k++) a = normed(mulV(M, a));
  const tip = params.tip ?? null;
  if (tip ? dot(a, tip) > 0 : a[[0, 1, 2].reduce((b, i) => (Math.abs(a[i]) > Math.abs(a[b]) ? i : b), 0)] < 0) a = a.map((x) => -x);
  const dirs = Rs.map((R) => mulV(R, a));
  const axisTracker = normed(mulV(Rm, a));
  const angles = dirs.map((d) => Math.acos(Math.min(1, Math.max(-1, dot(d, axisTracker)))));
  const wobble = Math.sqrt(angles.reduce((s, x) => s + x * x, 0) / angles.length);
  const noise = wobble * Math.sqrt(poses.length / Math.max(1, poses.length - 2));
  const uncertainty = noise / Math.sqrt(poses.length);
  const cov = [0, 1, 2].map((i) => [0, 1, 2].map((j) => ((uncertainty ** 2) / 2) * ((i === j ? 1 : 0) - a[i] * a[j])));
  // Spin angle of each pose about the axis, relative to the first pose.
  const e1 = normed(cross(a, Math.abs(a[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0]));
  const spins = Rs.map((R) => {
    const u = tMul(Rs[0], mulV(R, e1)); // R₀ᵀ R_i e1, in the tool frame
    return Math.atan2(dot(cross(e1, u), a), dot(e1, u));
  });
  const mean = spins.reduce((s, x) => s + x, 0) / spins.length;
  const spinRms = Math.sqrt(spins.reduce((s, x) => s + (x - mean) ** 2, 0) / spins.length);
  const result = {
    axis: a,
    axis_tracker: axisTracker,
    axis_covariance_rad2: cov,
    uncertainty_deg: uncertainty * rad2deg,
    noise_deg: noise * rad2deg,
    spin_rms_deg: spinRms * rad2deg,
    spin_range_deg: (Math.max(...spins) - Math.min(...spins)) * rad2deg,
    wobble_deg: wobble * rad2deg,
    frames_used: poses.length,
  };
  if (tip) {
    const x = normed(cross(Math.abs(a[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0], a));
    const y = cross(a, x);
    result.tip = tip;
    result.tip_frame = [[x[0], y[0], a[0], tip[0]], [x[1], y[1], a[1], tip[1]], [x[2], y[2], a[2], tip[2]], [0, 0, 0, 1]];
    if (tool) {
      const { builtin: _b, ...spec } = structuredClone(tool);
      result.tool = { ...spec, tip, shaft_axis: a };
    }
  }
  return result;
}

// ---------- canned results ----------
function evalF(sys, theta, phi) {
  return ['x', 'y', 'z'].map((a) => sys.terms.reduce((s, t, i) => s + sys.coefficients[a][i] * theta ** t.theta * phi ** t.phi, 0));
}
function fitResult(job) {
  const model = structuredClone(table3);
  model.name = `fit-${job.id}`;
  for (const a of ['x', 'y', 'z']) model.systematic.coefficients[a] = model.systematic.coefficients[a].map((c) => c * (0.85 + 0.1 * rand()));
  model.random.covariance = [
    [0.021 ** 2, 0, 0],
    [0, 0.03 ** 2, 0],
    [0, 0, 0.12 ** 2],
  ];
  const samples = Array.from({ length: 2000 }, () => {
    const theta = -4 + 22 * gauss();
    const phi = -18 + 23 * gauss();
    const f = evalF(table3.systematic, theta, phi);
    return { theta, phi, error: [f[0] + 0.023 * gauss(), f[1] + 0.026 * gauss(), f[2] + 0.11 * gauss()] };
  });
  const stored = storeModel(String(job.params.tracker), model, { job: job.id, kind: 'fit_error_model' });
  if (job.params.activate !== false && trackers.has(String(job.params.tracker))) trackers.get(String(job.params.tracker)).active_model_id = stored.id;
  const c = (x, y, z) => ({ x, y, z });
  return {
    model_id: stored.id,
    version: stored.version,
    activated: job.params.activate !== false,
    model,
    diagnostics: {
      method: job.params.method ?? 'paper',
      reference: job.params.reference ?? 'stored',
      samples: 92620,
      loo_samples: samples,
      frames_used: 4210,
      random: { frames_used: 5838, sigma_mm: c(0.021, 0.03, 0.12), worst_condition: 3.2 },
      notes: ['The constant term is not observable from rigid-body data; its value comes from the correlation with the other terms.'],
      residual_rms_mm: c(0.024, 0.027, 0.112),
      correlations: { theta: c(-0.62, 0.05, 0.1), phi: c(0.04, -0.58, 0.21), x: c(0.02, 0.01, 0.0), y: c(0.0, 0.03, 0.01), z: c(0.01, 0.0, 0.04), speed: c(0.0, 0.01, 0.02) },
    },
  };
}
function storeModel(tracker, model, source) {
  const versions = [...models.values()].filter((m) => m.tracker === tracker);
  const m = { id: nextModel++, version: versions.length + 1, tracker, created_at: now(), source, model };
  models.set(m.id, m);
  return m;
}
const counts = Array.from({ length: 20 }, (_, i) => 22 - i);
const CANNED = {
  reference_body: () => ({ tool: tools.get('standard-pointer'), iterations: 4, max_change_mm: 0.0004, frames_used: 5838, nominal_fre_rms_mm: 0.061, fre_rms_mm: 0.052 }),
  synthesize_session: (job) => {
    const id = nextSession++;
    sessions.set(id, { meta: { id, tracker: job.params.tracker, tool: job.params.tool, kind: 'markers', frames: 5530, markers: 22, frame_rate_hz: 30, seen_fraction: 0.72, sha256: 'f'.repeat(64), created_at: now(), stats: null }, frames: { kind: 'markers', markers: [], frames: [] } });
    return { session: id };
  },
  simulate_calibration: () => ({
    models: [
      { label: 'two-component (paper Table 3)', pts_rms_mm: { mean: 0.241, median: 0.239, sd: 0.021 }, e_cal_mm: { mean: 0.104, median: 0.097, sd: 0.046 }, corr_pts_ecal: 0.04 },
      { label: 'model 2 (independent)', pts_rms_mm: { mean: 0.252, median: 0.25, sd: 0.02 }, e_cal_mm: { mean: 0.061, median: 0.057, sd: 0.027 }, corr_pts_ecal: 0.07 },
      { label: 'model 3 (independent)', pts_rms_mm: { mean: 0.139, median: 0.138, sd: 0.012 }, e_cal_mm: { mean: 0.047, median: 0.044, sd: 0.021 }, corr_pts_ecal: -0.02 },
    ],
  }),
  simulate_visibility: () => ({
    visible_counts: counts,
    measured_e_cal_mm: counts.map((n) => 0.02 + 2.4 / n ** 1.6 + 0.01 * rand()),
    corrected_e_cal_mm: counts.map((n) => 0.02 + 1.2 / n ** 1.6),
    models: [
      { label: 'two-component (paper Table 3)', e_cal_mm: counts.map((n) => 0.02 + 2.3 / n ** 1.6) },
      { label: 'homogeneous anisotropic', e_cal_mm: counts.map((n) => 0.01 + 0.6 / n ** 1.5) },
      { label: 'isotropic', e_cal_mm: counts.map((n) => 0.01 + 0.5 / n ** 1.5) },
    ],
  }),
  simulate_laparoscope: (job) => {
    const rows = [];
    for (const collar of job.params.collars ?? ['collar-flat', 'collar-bumpy'])
      for (const model of ['two-component (paper Table 3)', 'independent'])
        for (const k of job.params.obscured ?? [0, 1, 2, 3, 4, 5, 6]) {
          const two = model.startsWith('two');
          const bumpy = collar.includes('bumpy');
          rows.push({ collar, model, obscured: k, rms_projected_error_mm: two ? 0.5 + (bumpy ? 0.45 : 0.2) * k ** 1.3 * 0.5 : 0.35 + 0.06 * k ** 1.4 });
        }
    const distances = job.params.distances_mm ?? [0, 10, 20, 50, 100, 150, 200, 300];
    const distance_sweep = [];
    for (const collar of ['collar-flat', 'collar-bumpy'])
      for (const d of distances) distance_sweep.push({ collar, model: 'two-component (paper Table 3)', obscured: 7, distance_mm: d, rms_projected_error_mm: collar.includes('bumpy') ? 0.9 + 0.011 * d : 1.0 + 0.006 * d });
    return { rows, distance_sweep };
  },
  validate_estimation: () => ({
    random: { sigma_true: { x: 0.023, y: 0.026, z: 0.11 }, sigma_estimated: { x: 0.0228, y: 0.0262, z: 0.109 } },
    systematic: { mean_abs_true: { x: 0.0407, y: 0.0431, z: 0.1337 }, mean_abs_estimated: { x: 0.0399, y: 0.0425, z: 0.131 }, mean_abs_difference: { x: 0.003, y: 0.002, z: 0.006 }, percent: { x: -2.0, y: -1.4, z: -2.0 } },
  }),
  reproduce_paper: () => reproduce(),
};

/** reproduce_paper: the claim table with each claim's machine-readable figures, in the server's shape (core/src/sim/reproduce.rs). */
function reproduce() {
  const mean = (v) => v.reduce((a, b) => a + b, 0) / v.length;
  const over = (curve, lo, hi) => mean(counts.flatMap((n, i) => (n >= lo && n <= hi ? [curve[i]] : [])));
  // R3/R4: E_cal as markers are masked, 22 → 3 seen (0 at 22: the all-22 calibration against itself).
  const curve = (a, b, p, noise = 0) => counts.map((n) => (n === 22 ? 0 : a + b / n ** p + noise * rand()));
  const measured = curve(0.02, 2.4, 1.6, 0.01);
  const corrected = curve(0.01, 0.9, 1.6, 0.004);
  const models = [
    ['two-component (truth)', curve(0.02, 2.3, 1.6, 0.008)],
    ['two-component (fitted)', curve(0.02, 2.2, 1.6, 0.008)],
    ['independent homogeneous anisotropic (Wiles, composite FRE)', curve(0.01, 0.6, 1.5)],
    ['independent heterogeneous anisotropic (per marker)', curve(0.01, 0.55, 1.5)],
    ['independent isotropic (eq. 3, FLE from FRE)', curve(0.01, 0.5, 1.5)],
  ].map(([label, e_cal_mm]) => ({ label, e_cal_mm, rms_difference_to_measured_mm: Math.sqrt(mean(e_cal_mm.map((e, i) => (e - measured[i]) ** 2))) }));
  const bestIndependent = Math.min(...models.filter((m) => m.label.startsWith('independent')).map((m) => m.rms_difference_to_measured_mm));
  const ratio3 = bestIndependent / models[0].rms_difference_to_measured_mm;
  const [lo, hi] = [3, 12];
  const before = over(measured, lo, hi);
  const after = over(corrected, lo, hi);
  const drop = (100 * (before - after)) / before;
  // R5: 150 simulated calibrations × 100 poses per model.
  const stat = (m, sd) => ({ mean: m, median: m * 0.98, sd });
  const calib = [
    { label: 'two-component', pts_rms_mm: stat(0.177, 0.011), e_cal_mm: stat(0.104 + 0.01 * rand(), 0.035), corr_pts_ecal: 0.012 },
    { label: 'model-2', pts_rms_mm: stat(0.256, 0.016), e_cal_mm: stat(0.061, 0.027), corr_pts_ecal: -0.037 },
    { label: 'model-3', pts_rms_mm: stat(0.125, 0.007), e_cal_mm: stat(0.047, 0.021), corr_pts_ecal: -0.061 },
  ];
  const ratio5 = calib[0].e_cal_mm.mean / calib[2].e_cal_mm.mean;
  const maxCorr = Math.max(...calib.map((m) => Math.abs(m.corr_pts_ecal)));
  // R6: RMS projected target error against 0–6 obscured IREDs.
  const rows = Array.from({ length: 7 }, (_, k) => {
    const independent = 0.67 + 0.05 * k ** 1.4;
    return { obscured: k, flat_two_component: 0.45 + 0.03 * k ** 1.5, bumpy_two_component: 0.5 + 0.12 * k ** 1.7, flat_independent: independent, bumpy_independent: independent * (1 + 0.01 * rand()) };
  });
  const gap6 = rows[6].bumpy_two_component - rows[6].flat_two_component;
  // R7: 5 IREDs seen, 0–30 mm along the scope axis from their centroid.
  const points = Array.from({ length: 31 }, (_, d) => ({ distance_mm: d, flat: 0.146 + 0.0004 * d ** 1.5, bumpy: 0.141 + 0.0025 * d ** 1.5 }));
  const crossing = points.find((p) => p.flat < p.bumpy)?.distance_mm ?? null;
  const failing = points.filter((p) => p.distance_mm >= 10 && p.flat >= p.bumpy).map((p) => p.distance_mm);
  const zeroOk = Math.abs(points[0].flat - points[0].bumpy) <= 0.15 * points[0].flat;
  const f3 = (v) => v.toFixed(3);
  return {
    quick: true,
    seed: 1,
    sizes: { quick_changes: 'quick: R3 averages 2 simulated repeats per model instead of 10; R5 runs 150 calibrations per model instead of 1000; R6/R7 use 1500 laparoscope poses instead of 6000.' },
    claims: [
      { id: 'R1', claim: 'random FLE from the flat pointer FRE recovers the true σ', paper: [0.021, 0.03, 0.12], measured: [0.0229, 0.0261, 0.1093], holds: true, figures: { sigma_true: { x: 0.023, y: 0.026, z: 0.11 }, sigma_estimated: { x: 0.0229, y: 0.0261, z: 0.1093 } } },
      { id: 'R2', claim: 'leave-one-out fitting recovers the systematic function; a refined body underestimates it', paper: '-18.7 %, -23.2 %, -32.6 %', measured: '-2.1 %, -1.5 %, -2.4 % / -19.8 %, -8.0 %, -21.7 %', holds: true },
      {
        id: 'R3',
        claim: 'E_cal as markers are masked (22 → 3 seen) is followed by the two-component model, not by independent models',
        paper: 'Fig. 11',
        measured: `RMS difference to measured ${f3(models[0].rms_difference_to_measured_mm)} mm (two-component) vs ${f3(bestIndependent)} mm (best independent): ${ratio3.toFixed(2)}×`,
        holds: ratio3 >= 2,
        figures: { visible_counts: counts, measured_e_cal_mm: measured, models, ratio_best_independent_to_two_component: ratio3, frames_used: 2533, repeats: 2 },
      },
      {
        id: 'R4',
        claim: 'correcting for the systematic error lowers E_cal at low visibility',
        paper: 'Fig. 12',
        measured: `mean E_cal over ${lo}–${hi} seen: ${f3(before)} mm measured, ${f3(after)} mm corrected (−${drop.toFixed(1)} %)`,
        holds: drop >= 30,
        figures: { visible_counts: counts, measured_e_cal_mm: measured, corrected_e_cal_mm: corrected, visible_range: [lo, hi], mean_measured_mm: before, mean_corrected_mm: after, drop_percent: drop },
      },
      {
        id: 'R5',
        claim: 'independent models underestimate E_cal; PTS does not predict E_cal',
        paper: 'Fig. 13: about 0.1 vs 0.05 mm',
        measured: `${f3(calib[0].e_cal_mm.mean)} vs ${f3(calib[2].e_cal_mm.mean)} mm (${ratio5.toFixed(2)}×), max |corr| ${f3(maxCorr)}`,
        holds: ratio5 >= 2 && maxCorr < 0.3,
        figures: { models: calib, ratio_two_component_to_model3: ratio5, max_abs_corr: maxCorr, repeats: 150, poses: 100 },
      },
      {
        id: 'R6',
        claim: 'flat collar beats bumpy under the two-component model',
        paper: 'Fig. 16: ~2 mm at 6 obscured',
        measured: `gap ${f3(gap6)} mm at 6 obscured`,
        holds: gap6 > 0,
        figures: { rows, gap_at_6_mm: gap6, failures: [] },
      },
      {
        id: 'R7',
        claim: 'beyond about 10 mm from the collar the flat collar wins',
        paper: 'Fig. 17',
        measured: `flat below bumpy from ${crossing ?? 'no distance'} mm; at 0 mm ${zeroOk ? 'within' : 'NOT within'} 15 %`,
        holds: !failing.length && zeroOk,
        figures: { points, first_distance_flat_below_mm: crossing, failing_distances_mm: failing, within_15_percent_at_0: zeroOk },
      },
    ],
  };
}

// ---------- jobs ----------
function publicJob(j) {
  const { result: _r, timer: _t, listeners: _l, ...rest } = j;
  return rest;
}
function notify(j) {
  for (const l of j.listeners) l(j);
}
function finish(j, status, error = null) {
  clearInterval(j.timer);
  Object.assign(j, { status, finished_at: now(), error });
  if (status === 'succeeded') j.progress = 1;
  notify(j);
}
function startJob(kind, params) {
  const j = { id: nextJob++, kind, status: 'queued', progress: 0, stage: 'queued', params, created_at: now(), started_at: null, finished_at: null, error: null, listeners: new Set() };
  jobs.set(j.id, j);
  const duration = Number(params.repeats >= 100000 ? 60000 : kind === 'reproduce_paper' ? 3000 : 1500);
  const t0 = Date.now() + 300;
  j.timer = setInterval(() => {
    if (Date.now() < t0) return;
    if (j.status === 'queued') Object.assign(j, { status: 'running', started_at: now(), stage: 'starting' });
    j.progress = Math.min(0.99, (Date.now() - t0) / duration);
    j.stage = j.progress < 0.5 ? 'computing' : 'summarising';
    if (Date.now() - t0 >= duration) {
      try {
        if (kind === 'pivot_calibration') {
          const s = sessions.get(Number(params.session));
          j.result = pivot(s.frames, params, s.meta);
        } else if (kind === 'spin_calibration') {
          const s = sessions.get(Number(params.session));
          const tip = params.pivot_job != null ? jobs.get(params.pivot_job).result.tip : params.tip;
          j.result = spin(s.frames, { tip }, tools.get(params.tool ?? s.meta.tool));
        } else if (kind === 'fit_error_model') j.result = fitResult(j);
        else j.result = CANNED[kind](j);
        finish(j, 'succeeded');
      } catch (e) {
        finish(j, 'failed', { title: 'cannot run', detail: String(e.message ?? e) });
      }
      return;
    }
    notify(j);
  }, 100);
  return j;
}
const KINDS = ['pivot_calibration', 'spin_calibration', 'reference_body', 'fit_error_model', 'synthesize_session', 'simulate_calibration', 'simulate_visibility', 'simulate_laparoscope', 'validate_estimation', 'reproduce_paper'];
function checkParams(kind, p) {
  const errors = [];
  if (['pivot_calibration', 'spin_calibration', 'reference_body', 'simulate_visibility'].includes(kind)) {
    if (!Number.isInteger(p.session)) errors.push({ field: 'params.session', message: 'a session id is required' });
    else if (!sessions.has(p.session)) return { status: 404, detail: `no session ${p.session}` };
    else if (kind.endsWith('_calibration') && sessions.get(p.session).frames.kind !== 'poses') errors.push({ field: 'params.session', message: 'the mock calibrates pose sessions only' });
  }
  if (kind === 'spin_calibration') {
    const known = ['session', 'tool', 'tip', 'pivot_job'];
    for (const k of Object.keys(p)) if (!known.includes(k)) errors.push({ field: `params.${k}`, message: 'unknown field' });
    if (p.tool != null && !tools.has(p.tool)) errors.push({ field: 'params.tool', message: `no tool ${p.tool}` });
    if (p.tip != null && p.pivot_job != null) errors.push({ field: 'params.tip', message: 'at most one of tip and pivot_job' }, { field: 'params.pivot_job', message: 'at most one of tip and pivot_job' });
    else if (p.tip != null && !(Array.isArray(p.tip) && p.tip.length === 3 && p.tip.every(Number.isFinite))) errors.push({ field: 'params.tip', message: 'three finite numbers, mm' });
    else if (p.pivot_job != null) {
      const pj = jobs.get(p.pivot_job);
      if (!pj || pj.kind !== 'pivot_calibration' || pj.status !== 'succeeded') errors.push({ field: 'params.pivot_job', message: `job ${p.pivot_job} is not a succeeded pivot_calibration job` });
    }
  }
  if (kind === 'pivot_calibration') {
    const known = ['session', 'tool', 'method', 'ransac', 'iterative', 'predict_samples', 'predict_seed'];
    for (const k of Object.keys(p)) if (!known.includes(k)) errors.push({ field: `params.${k}`, message: 'unknown field' });
    const method = p.method ?? 'algebraic';
    if (!['algebraic', 'sphere', 'ransac', 'iterative'].includes(method)) errors.push({ field: 'params.method', message: 'one of algebraic, sphere, ransac, iterative' });
    for (const k of ['ransac', 'iterative']) if (p[k] != null && method !== k) errors.push({ field: `params.${k}`, message: `settings of method ${k}, but the method is ${method}` });
    if (p.predict_samples != null && !(Number.isInteger(p.predict_samples) && p.predict_samples >= 1)) errors.push({ field: 'params.predict_samples', message: 'an integer ≥ 1' });
    if (p.predict_seed != null && !Number.isInteger(p.predict_seed)) errors.push({ field: 'params.predict_seed', message: 'an integer' });
  }
  if (kind === 'fit_error_model' && !trackers.has(String(p.tracker))) errors.push({ field: 'params.tracker', message: `no tracker ${p.tracker}` });
  for (const k of ['repeats', 'poses']) if (typeof p[k] === 'number' && p[k] > 1_000_000) errors.push({ field: `params.${k}`, message: 'at most 1,000,000' });
  return errors.length ? { status: 422, detail: 'job params cannot run', errors } : null;
}

// ---------- real time: POST /predict ----------
/**
 * A canned prediction with the server's shape and its validation of the
 * body. The clamp is a fixed rule, to exercise the client's display: once
 * the tool's z axis tilts more than 60° from the tracker's (acos R₃₃), every
 * visible marker is listed as clamped, with a warning; the bias grows with
 * the tilt (held at 60°), the covariance is the model's random part.
 */
const finite = (v, n) => Array.isArray(v) && v.length === n && v.every((x) => typeof x === 'number' && Number.isFinite(x));

/** The server's refusal of a pose (shape 400, not a proper rotation 422), or null. */
function poseProblem(pose) {
  const R = pose?.rotation;
  const T = pose?.translation;
  if (!(Array.isArray(R) && R.length === 3 && R.every((r) => finite(r, 3)))) return { status: 400, detail: 'invalid field pose.rotation', errors: [{ field: 'pose.rotation', message: 'expected 3 rows of 3 numbers' }] };
  if (!finite(T, 3)) return { status: 400, detail: 'invalid field pose.translation', errors: [{ field: 'pose.translation', message: 'expected an array of length 3' }] };
  const RRt = R.map((r) => R.map((q) => r[0] * q[0] + r[1] * q[1] + r[2] * q[2]));
  const det = R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1]) - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0]) + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0]);
  if (RRt.some((r, i) => r.some((v, j) => Math.abs(v - (i === j ? 1 : 0)) > 1e-6)) || Math.abs(det - 1) > 1e-6)
    return { status: 422, detail: 'invalid field pose.rotation', errors: [{ field: 'pose.rotation', message: 'must be a proper rotation (orthonormal, determinant +1, within 0.000001)' }] };
  return null;
}

function predict(b) {
  if (!b || typeof b !== 'object' || Array.isArray(b)) return { status: 400, detail: 'the body is not a JSON object' };
  const tool = typeof b.tool === 'string' ? tools.get(b.tool) : b.tool;
  if (typeof b.tool === 'string' && !tool) return { status: 404, detail: `tool "${b.tool}" not found` };
  if (!tool?.markers) return { status: 422, detail: 'invalid field tool', errors: [{ field: 'tool', message: 'a stored tool name or a tool' }] };
  let model;
  let label;
  if (b.model?.builtin != null) {
    if (b.model.builtin !== 'paper-table3') return { status: 404, detail: `builtin model "${b.model.builtin}" not found` };
    [model, label] = [table3, b.model.label ?? 'paper-table3'];
  } else if (b.model?.model_id != null) {
    const stored = models.get(b.model.model_id);
    if (!stored) return { status: 404, detail: `model "${b.model.model_id}" not found` };
    [model, label] = [stored.model, b.model.label ?? `model-${stored.id}`];
  } else if (b.model?.inline) [model, label] = [b.model.inline, b.model.label ?? 'inline-0'];
  else return { status: 422, detail: 'invalid field model', errors: [{ field: 'model', message: 'one of model_id, builtin, inline' }] };
  const R = b.pose?.rotation;
  const T = b.pose?.translation;
  const refused = poseProblem(b.pose);
  if (refused) return refused;
  const ids = tool.markers.map((m) => m.id);
  let visible = ids;
  if (b.visible != null) {
    if (!Array.isArray(b.visible)) return { status: 400, detail: 'invalid field visible', errors: [{ field: 'visible', message: 'expected a list of marker ids' }] };
    const errors = [];
    b.visible.forEach((id, i) => {
      if (!ids.includes(id)) errors.push({ field: `visible[${i}]`, message: `tool "${tool.name}" has no marker "${id}"` });
      else if (b.visible.indexOf(id) !== i) errors.push({ field: `visible[${i}]`, message: `marker "${id}" is listed twice` });
    });
    if (!errors.length && b.visible.length < 3) errors.push({ field: 'visible', message: `at least 3 visible markers are needed, got ${b.visible.length}` });
    if (errors.length) return { status: 422, detail: `invalid field ${errors[0].field}: ${errors[0].message}`, errors };
    visible = b.visible;
  }
  const targets = b.targets ?? { ...(tool.tip ? { tip: tool.tip } : {}), ...(tool.targets ?? {}) };
  if (!Object.keys(targets).length) return { status: 422, detail: 'invalid field targets: give at least one target', errors: [{ field: 'targets', message: 'give at least one target' }] };
  const tilt = (Math.acos(Math.min(1, Math.max(-1, R[2][2]))) * 180) / Math.PI;
  const clamped = tilt > 60 ? [...visible] : [];
  const cov = model.random?.covariance ?? [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
  const k = model.systematic ? Math.min(tilt, 60) / 60 : 0;
  const out = {};
  for (const [name, p] of Object.entries(targets)) {
    const lever = Math.hypot(...p) / 130; // the pointer's tip is 130 mm out
    const bias = [0.01 * k * lever, 0.2 * k * lever, -0.095 + 0.6 * k];
    const rms = Math.sqrt(bias.reduce((a, v) => a + v * v, 0) + cov[0][0] + cov[1][1] + cov[2][2]);
    out[name] = { bias_mm: bias, covariance_mm2: cov, rms_mm: rms };
  }
  const warnings = clamped.length
    ? [`outside the model's domain (θ -60 to 60°, φ -60 to 60°), so f was evaluated at the clamped angles: ${clamped.map((id) => `${id} (tilt ${tilt.toFixed(1)}°)`).join(', ')}`]
    : [];
  return { status: 200, body: { model: label, visible, targets: out, clamped_markers: clamped, warnings } };
}

// ---------- real time: POST /trackers/{tracker}/correct ----------
/**
 * A plausible correction of a reported pose (or of measured markers) with the
 * server's shape and checks: the tracker's active model or `model_id` (404
 * "no active model" without either), every active marker of the tool seen at
 * the pose. The systematic error is a fixed f growing with the tilt as
 * /predict's bias does (held at 60°), and the clamp is /predict's rule: past
 * a 60° tilt every marker is clamped, with a warning.
 */
function correct(trackerName, b) {
  const t = trackers.get(trackerName);
  if (!t) return { status: 404, detail: `no tracker ${trackerName}` };
  if (!b || typeof b !== 'object' || Array.isArray(b)) return { status: 400, detail: 'the body is not a JSON object' };
  const unknown = Object.keys(b).filter((k) => !['tool', 'pose', 'markers', 'model_id'].includes(k));
  if (unknown.length) return { status: 400, detail: `unknown field ${unknown[0]}`, errors: [{ field: unknown[0], message: 'unknown field' }] };
  if (typeof b.tool !== 'string') return { status: 422, detail: 'invalid field tool', errors: [{ field: 'tool', message: 'a stored tool name' }] };
  const tool = tools.get(b.tool);
  if (!tool) return { status: 404, detail: `tool "${b.tool}" not found` };
  if ((b.pose == null) === (b.markers == null)) return { status: 422, detail: 'give exactly one of pose, markers', errors: [{ field: 'pose', message: 'give exactly one of pose, markers' }] };
  let stored;
  if (b.model_id != null) {
    if (!(Number.isInteger(b.model_id) && b.model_id >= 1)) return { status: 422, detail: 'invalid field model_id', errors: [{ field: 'model_id', message: 'an integer ≥ 1' }] };
    stored = models.get(b.model_id);
    if (!stored || stored.tracker !== t.name) return { status: 404, detail: `model "${b.model_id}" of tracker "${t.name}" not found` };
  } else {
    stored = t.active_model_id != null ? models.get(t.active_model_id) : null;
    if (!stored) return { status: 404, detail: 'no active model' };
  }
  const apply = (R, T, p) => [0, 1, 2].map((i) => R[i][0] * p[0] + R[i][1] * p[1] + R[i][2] * p[2] + T[i]);
  let R;
  let T;
  let measured;
  if (b.pose != null) {
    R = b.pose.rotation;
    T = b.pose.translation;
    const refused = poseProblem(b.pose);
    if (refused) return refused;
    measured = Object.fromEntries(tool.markers.map((m) => [m.id, apply(R, T, m.position)]));
  } else {
    // Markers: taken as measured at the tool's canonical pose (the mock does not register).
    const given = Object.entries(b.markers ?? {});
    if (given.length < 3) return { status: 422, detail: 'at least 3 markers', errors: [{ field: 'markers', message: `at least 3 markers are needed, got ${given.length}` }] };
    measured = Object.fromEntries(given);
    R = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
    T = [0, 1, 2].map((i) => given.reduce((a, [, p]) => a + p[i], 0) / given.length);
  }
  const tilt = (Math.acos(Math.min(1, Math.max(-1, R[2][2]))) * 180) / Math.PI;
  const ids = Object.keys(measured);
  const clamped = stored.model.systematic && tilt > 60 ? [...ids] : [];
  const k = stored.model.systematic ? Math.min(tilt, 60) / 60 : 0;
  const f = [0.01 * k, 0.2 * k, -0.095 * (stored.model.systematic ? 1 : 0) + 0.6 * k];
  const corrected = Object.fromEntries(ids.map((id) => [id, measured[id].map((v, i) => v - f[i])]));
  const warnings = clamped.length
    ? [`outside the model's domain (θ -60 to 60°, φ -60 to 60°), so f was evaluated at the clamped angles: ${clamped.map((id) => `${id} (tilt ${tilt.toFixed(1)}°)`).join(', ')}`]
    : [];
  const sys = !!stored.model.systematic;
  return {
    status: 200,
    body: {
      corrected,
      pose: { rotation: R, translation: T.map((v, i) => v - f[i]) },
      // As the server: a reported pose has no measured markers, so no FRE.
      fre_mm: sys && b.pose == null ? 0.004 + 0.01 * k : 0,
      model_id: stored.id,
      pose_residual_mm: b.pose != null ? (sys ? 0.0008 + 0.002 * k : 0) : null,
      iterations: sys ? 3 : 0,
      converged: true,
      expected_fre_mm: null,
      clamped_markers: clamped,
      warnings,
    },
  };
}

// ---------- routing ----------
async function api(req, res, url) {
  const p = url.pathname.replace(/^\/api\/v1/, '');
  const m = (re) => p.match(re);
  const method = req.method;
  if (token && req.headers.authorization !== `Bearer ${token}`)
    return problem(res, 401, 'Unauthorized', req.headers.authorization ? 'unknown token' : 'this server needs a token: Authorization: Bearer <token>');
  let r;
  if (p === '/trackers' && method === 'GET') return json(res, 200, [...trackers.values()]);
  if (p === '/trackers' && method === 'POST') {
    const b = parseJson(await readBody(req));
    if (!b || typeof b !== 'object') return problem(res, 400, 'Bad Request', 'the body is not JSON');
    if (typeof b.name !== 'string' || !NAME.test(b.name)) return problem(res, 422, 'Unprocessable Entity', 'invalid field name', [{ field: 'name', message: "must be 1 to 64 characters of A-Z, a-z, 0-9, '.', '_' or '-'" }]);
    if (trackers.has(b.name)) return problem(res, 409, 'Conflict', `a tracker named ${b.name} exists`, [{ field: 'name', message: 'taken' }]);
    const t = { name: b.name, vendor: b.vendor ?? null, model: b.model ?? null, serial: b.serial ?? null, notes: b.notes ?? null, created_at: now(), active_model_id: null };
    trackers.set(t.name, t);
    return json(res, 201, t, { Location: `/api/v1/trackers/${t.name}` });
  }
  if ((r = m(/^\/trackers\/([^/]+)$/)) && method === 'GET') {
    const t = trackers.get(decodeURIComponent(r[1]));
    return t ? json(res, 200, t) : problem(res, 404, 'Not Found', `no tracker ${r[1]}`);
  }
  if ((r = m(/^\/trackers\/([^/]+)\/sessions$/))) {
    const name = decodeURIComponent(r[1]);
    if (!trackers.has(name)) return problem(res, 404, 'Not Found', `no tracker ${name}`);
    if (method === 'GET') return json(res, 200, [...sessions.values()].filter((s) => s.meta.tracker === name).map((s) => s.meta));
    const tool = url.searchParams.get('tool');
    const format = url.searchParams.get('format') ?? (req.headers['content-type']?.includes('json') ? 'json' : null);
    if (!tool || !tools.has(tool)) return problem(res, tool ? 404 : 422, tool ? 'Not Found' : 'Unprocessable Entity', tool ? `no tool ${tool}` : 'tool is required', [{ field: 'tool', message: tool ? 'unknown tool' : 'required' }]);
    if (!['json', 'csv-long', 'csv-wide', 'csv-poses', 'c3d', 'n3d'].includes(format)) return problem(res, 415, 'Unsupported Media Type', `format ${format}`, [{ field: 'format', message: 'unsupported' }]);
    const body = await readBody(req);
    let frames;
    try {
      if (format === 'csv-poses') frames = parseCsvPoses(body.toString('utf8'));
      else if (format === 'json') {
        frames = parseJson(body);
        if (!frames?.frames) throw { status: 400, errors: [{ field: 'body', message: 'not a session JSON' }] };
      } else throw { status: 415, errors: [{ field: 'format', message: `the mock server reads json and csv-poses only, not ${format}` }] };
    } catch (e) {
      if (!e.status) throw e;
      return problem(res, e.status, e.status === 400 ? 'Bad Request' : e.status === 415 ? 'Unsupported Media Type' : 'Unprocessable Entity', 'the session cannot be read', e.errors);
    }
    const id = nextSession++;
    const rate = Number(url.searchParams.get('frame_rate_hz')) || 30;
    const meta = { id, tracker: name, tool, kind: frames.kind, format, marker_ids: frames.markers ?? [], ignored_labels: [], frames: frames.frames.length, markers: frames.kind === 'poses' ? 0 : frames.markers.length, frame_rate_hz: rate, seen_fraction: 1, sha256: '0'.repeat(64), created_at: now(), stats: frames.kind === 'poses' ? sessionStats(frames) : null };
    sessions.set(id, { meta, frames });
    return json(res, 201, meta, { Location: `/api/v1/sessions/${id}` });
  }
  if ((r = m(/^\/sessions\/(\d+)(\/frames)?$/)) && method === 'GET') {
    const s = sessions.get(Number(r[1]));
    if (!s) return problem(res, 404, 'Not Found', `no session ${r[1]}`);
    return json(res, 200, r[2] ? s.frames : s.meta);
  }
  if ((r = m(/^\/trackers\/([^/]+)\/models$/))) {
    const name = decodeURIComponent(r[1]);
    if (!trackers.has(name)) return problem(res, 404, 'Not Found', `no tracker ${name}`);
    if (method === 'GET') return json(res, 200, [...models.values()].filter((x) => x.tracker === name));
    const b = parseJson(await readBody(req));
    if (!b || (!b.systematic && !b.random)) return problem(res, 422, 'Unprocessable Entity', 'a model needs a systematic or a random part', [{ field: 'systematic', message: 'missing' }]);
    return json(res, 201, storeModel(name, b, { import: true }));
  }
  if ((r = m(/^\/trackers\/([^/]+)\/model$/)) && method === 'GET') {
    const t = trackers.get(decodeURIComponent(r[1]));
    if (!t) return problem(res, 404, 'Not Found', `no tracker ${r[1]}`);
    const a = models.get(t.active_model_id);
    return a ? json(res, 200, a, { ETag: `"model-${a.id}"` }) : problem(res, 404, 'Not Found', 'no active model');
  }
  if ((r = m(/^\/trackers\/([^/]+)\/active-model$/)) && method === 'PUT') {
    const t = trackers.get(decodeURIComponent(r[1]));
    const b = parseJson(await readBody(req));
    if (!t) return problem(res, 404, 'Not Found', `no tracker ${r[1]}`);
    const mm = models.get(b?.model_id);
    if (!mm || mm.tracker !== t.name) return problem(res, 404, 'Not Found', `no model ${b?.model_id} of ${t.name}`);
    t.active_model_id = mm.id;
    return json(res, 200, t);
  }
  if ((r = m(/^\/models\/(\d+)$/)) && method === 'GET') {
    const mm = models.get(Number(r[1]));
    return mm ? json(res, 200, mm) : problem(res, 404, 'Not Found', `no model ${r[1]}`);
  }
  if (p === '/tools' && method === 'GET') return json(res, 200, [...tools.values()].sort((a, b) => a.name.localeCompare(b.name)));
  if (p === '/tools' && method === 'POST') {
    const b = parseJson(await readBody(req));
    if (!b) return problem(res, 400, 'Bad Request', 'the body is not JSON');
    const errors = [];
    if (typeof b.name !== 'string' || !NAME.test(b.name)) errors.push({ field: 'name', message: 'invalid name' });
    if (!Array.isArray(b.markers) || b.markers.length < 3) errors.push({ field: 'markers', message: 'at least 3 markers' });
    if (errors.length) return problem(res, 422, 'Unprocessable Entity', 'invalid tool', errors);
    if (tools.has(b.name)) return problem(res, 409, 'Conflict', `a tool named ${b.name} exists`);
    tools.set(b.name, b);
    return json(res, 201, b);
  }
  if ((r = m(/^\/tools\/([^/]+)$/)) && method === 'GET') {
    const t = tools.get(decodeURIComponent(r[1]));
    return t ? json(res, 200, t) : problem(res, 404, 'Not Found', `no tool ${r[1]}`);
  }
  if ((r = m(/^\/trackers\/([^/]+)\/correct$/)) && method === 'POST') {
    const out = correct(decodeURIComponent(r[1]), parseJson(await readBody(req)));
    if (out.status === 200) return json(res, 200, out.body);
    return problem(res, out.status, { 400: 'Bad Request', 404: 'Not Found' }[out.status] ?? 'Unprocessable Entity', out.detail, out.errors);
  }
  if (p === '/predict' && method === 'POST') {
    const out = predict(parseJson(await readBody(req)));
    if (out.status === 200) return json(res, 200, out.body);
    return problem(res, out.status, { 400: 'Bad Request', 404: 'Not Found' }[out.status] ?? 'Unprocessable Entity', out.detail, out.errors);
  }
  if (p === '/jobs' && method === 'POST') {
    const b = parseJson(await readBody(req));
    if (!b || typeof b !== 'object') return problem(res, 400, 'Bad Request', 'the body is not JSON');
    if (!KINDS.includes(b.kind)) return problem(res, 422, 'Unprocessable Entity', `unknown job kind ${b.kind}`, [{ field: 'kind', message: 'unknown' }]);
    const bad = checkParams(b.kind, b.params ?? {});
    if (bad) return problem(res, bad.status, bad.status === 404 ? 'Not Found' : 'Unprocessable Entity', bad.detail, bad.errors);
    const j = startJob(b.kind, b.params ?? {});
    return json(res, 202, publicJob(j), { Location: `/api/v1/jobs/${j.id}` });
  }
  if (p === '/jobs' && method === 'GET') {
    const st = url.searchParams.get('status');
    const kind = url.searchParams.get('kind');
    const list = [...jobs.values()].filter((j) => (!st || j.status === st) && (!kind || j.kind === kind)).reverse();
    return json(res, 200, { jobs: list.map(publicJob) });
  }
  if ((r = m(/^\/jobs\/(\d+)(\/[a-z]+)?$/))) {
    const j = jobs.get(Number(r[1]));
    if (!j) return problem(res, 404, 'Not Found', `no job ${r[1]}`);
    const sub = r[2] ?? '';
    if (sub === '' && method === 'GET') return json(res, 200, publicJob(j));
    if (sub === '/result' && method === 'GET') return j.status === 'succeeded' ? json(res, 200, j.result) : problem(res, 409, 'Conflict', `job ${j.id} is ${j.status}`);
    if (sub === '/cancel' && method === 'POST') {
      if (!['succeeded', 'failed', 'cancelled'].includes(j.status)) finish(j, 'cancelled');
      return json(res, 200, publicJob(j));
    }
    if (sub === '/events' && method === 'GET') {
      res.writeHead(200, { 'Content-Type': 'text/event-stream', 'Cache-Control': 'no-store' });
      const send = (jj) => {
        if (['succeeded', 'failed', 'cancelled'].includes(jj.status)) {
          res.end(`event: status\ndata: ${JSON.stringify(publicJob(jj))}\n\n`);
          j.listeners.delete(send);
        } else res.write(`event: progress\ndata: ${JSON.stringify({ progress: jj.progress, stage: jj.stage, status: jj.status })}\n\n`);
      };
      res.write(': mock events\n\n');
      j.listeners.add(send);
      send(j);
      req.on('close', () => j.listeners.delete(send));
      return;
    }
  }
  return problem(res, 404, 'Not Found', `no route ${url.pathname}`);
}

const TYPES = { '.html': 'text/html; charset=utf-8', '.js': 'text/javascript', '.css': 'text/css', '.svg': 'image/svg+xml', '.json': 'application/json', '.png': 'image/png' };
function serveStatic(req, res, url) {
  let file = path.join(dist, path.normalize(decodeURIComponent(url.pathname)).replace(/^(\.\.[/\\])+/, ''));
  if (!file.startsWith(dist) || !fs.existsSync(file) || fs.statSync(file).isDirectory()) file = path.join(dist, 'index.html');
  if (!fs.existsSync(file)) {
    res.writeHead(503, { 'Content-Type': 'text/plain' });
    return res.end('web-client/dist is not built: run `npm run build`');
  }
  res.writeHead(200, { 'Content-Type': TYPES[path.extname(file)] ?? 'application/octet-stream' });
  fs.createReadStream(file).pipe(res);
}

const server = http.createServer(async (req, res) => {
  const url = new URL(req.url, 'http://localhost');
  try {
    if (url.pathname === '/healthz') return json(res, 200, { status: 'ok', backend: 'sqlite' });
    if (url.pathname === '/api' || url.pathname.startsWith('/api/')) return await api(req, res, url);
    return serveStatic(req, res, url);
  } catch (e) {
    problem(res, 500, 'Internal Server Error', String(e?.message ?? e));
  }
});
server.listen(port, '127.0.0.1', () => {
  const a = server.address();
  console.log(`listening on http://127.0.0.1:${a.port}`);
});
for (const sig of ['SIGINT', 'SIGTERM']) process.on(sig, () => server.close(() => process.exit(0)) && setTimeout(() => process.exit(0), 500).unref());
