#!/usr/bin/env node
// End-to-end check of the web client in a real browser (playwright-core +
// Debian's chromium), against the real server or the mock.
//
//   TRACKERR_URL=http://127.0.0.1:18080 npm run e2e   # a running trackerr serve (built client in web-client/dist)
//   npm run e2e                                        # starts e2e/mock-server.mjs (with a token, to test the 401 flow)
//
// Env: TRACKERR_URL, TRACKERR_TOKEN (sent when the app asks for one), E2E_EXTRAS=0 (only the pivot flow),
// CHROMIUM (default /usr/bin/chromium), E2E_HEADED=1, E2E_TIMEOUT_MS (job wait, default 120000).
// Screenshots go to ../docs/screenshots/*.png against a real server, to $TMPDIR/trackerr-e2e-mock-screenshots/
// against the mock (E2E_SCREENSHOTS=DIR to choose); failures to $TMPDIR/trackerr-e2e-failures/.
// Exit code 0 only when every required check passed.
import { chromium } from 'playwright-core';
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
// Screenshots of a real server document the app (../docs/screenshots); the mock's are of canned data, kept out of docs/.
const shots = process.env.E2E_SCREENSHOTS
  ? path.resolve(process.env.E2E_SCREENSHOTS)
  : process.env.TRACKERR_URL
    ? path.resolve(here, '..', '..', 'docs', 'screenshots')
    : path.join(os.tmpdir(), 'trackerr-e2e-mock-screenshots');
const failures = path.join(os.tmpdir(), 'trackerr-e2e-failures');
fs.mkdirSync(shots, { recursive: true });
fs.mkdirSync(failures, { recursive: true });
const JOB_TIMEOUT = Number(process.env.E2E_TIMEOUT_MS ?? 120_000);

// ---------- reporting ----------
const results = [];
let page;
async function step(name, fn, { optional = false } = {}) {
  const t0 = Date.now();
  try {
    const note = await fn();
    results.push({ name, ok: true, note });
    console.log(`  ✓ ${name}${note ? ` — ${note}` : ''} (${Date.now() - t0} ms)`);
    return true;
  } catch (e) {
    results.push({ name, ok: optional, note: e.message, optional });
    console.log(`  ${optional ? '⚠' : '✗'} ${name}: ${e.message.split('\n')[0]}`);
    const file = path.join(failures, `${slug(name)}.png`);
    if (page && (await page.screenshot({ path: file, fullPage: true }).then(() => true, () => false))) console.log(`    screenshot of the failure: ${file}`);
    return false;
  }
}
const slug = (s) => s.toLowerCase().replace(/[^a-z0-9]+/g, '-').replace(/^-|-$/g, '').slice(0, 50);
const check = (cond, msg) => {
  if (!cond) throw new Error(msg);
};
const shot = (name) => page.screenshot({ path: path.join(shots, `${name}.png`), fullPage: true });

// ---------- the session file: 30 poses pivoting about a fixed tip ----------
function csvPoses() {
  const tip = [0, -130, 0]; // standard-pointer's tip, tool frame
  const q = [-235, -140, -2206]; // divot, tracker frame
  const rad = Math.PI / 180;
  const mul = (A, B) => A.map((r) => [0, 1, 2].map((j) => r[0] * B[0][j] + r[1] * B[1][j] + r[2] * B[2][j]));
  const Rx = (a) => [[1, 0, 0], [0, Math.cos(a), -Math.sin(a)], [0, Math.sin(a), Math.cos(a)]];
  const Ry = (a) => [[Math.cos(a), 0, Math.sin(a)], [0, 1, 0], [-Math.sin(a), 0, Math.cos(a)]];
  let s = 7;
  const noise = () => ((s = (s * 16807) % 2147483647) / 2147483647 - 0.5) * 0.4; // ±0.2 mm
  const head = ['frame', 'time', ...Array.from({ length: 16 }, (_, i) => `m${Math.floor(i / 4)}${i % 4}`)];
  const rows = [head.join(',')];
  for (let k = 0; k < 30; k++) {
    const a = 25 * Math.sin((2 * Math.PI * k) / 30) * rad; // about X
    const b = 25 * Math.cos((2 * Math.PI * k) / 30) * rad; // about Y
    const R = mul(Rx(a), Ry(b));
    const T = [0, 1, 2].map((i) => q[i] - (R[i][0] * tip[0] + R[i][1] * tip[1] + R[i][2] * tip[2]) + noise());
    const m = [...R[0], T[0], ...R[1], T[1], ...R[2], T[2], 0, 0, 0, 1];
    rows.push([k, (k / 30).toFixed(6), ...m.map((v) => v.toFixed(6))].join(','));
  }
  return rows.join('\n') + '\n';
}

// ---------- a spin recording: a tool spun about its own shaft, its tip fixed ----------
const normalize = (v) => {
  const n = Math.hypot(...v);
  return v.map((x) => x / n);
};
/** Rodrigues: the rotation by `angle` (rad) about the unit `axis`. */
function rot(axis, angle) {
  const [x, y, z] = axis;
  const c = Math.cos(angle);
  const s = Math.sin(angle);
  const C = 1 - c;
  return [
    [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
    [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
    [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
  ];
}
const mat3 = (A, B) => A.map((r) => [0, 1, 2].map((j) => r[0] * B[0][j] + r[1] * B[1][j] + r[2] * B[2][j]));

// ---------- the Correct a pose panel of the tracker page ----------
/** Types a reported pose (Euler angles, degrees) into the panel, submits it, and checks the body sent. */
async function correctAt(euler, T = [-235, -140, -2200]) {
  await page.locator('[data-testid="correct-tool"] option[value="standard-pointer"]').waitFor({ state: 'attached' });
  await page.getByTestId('correct-tool').selectOption('standard-pointer');
  for (const [i, a] of ['x', 'y', 'z'].entries()) await page.getByTestId(`correct-euler-${a}`).fill(String(euler[i]));
  for (const [i, a] of ['x', 'y', 'z'].entries()) await page.getByTestId(`correct-t-${a}`).fill(String(T[i]));
  const [resp] = await Promise.all([page.waitForResponse((r) => /\/api\/v1\/trackers\/[^/]+\/correct$/.test(r.url()) && r.request().method() === 'POST'), page.getByTestId('correct-submit').click()]);
  const sent = resp.request().postDataJSON();
  const rad = Math.PI / 180;
  const [cx, sx, cy, sy, cz, sz] = euler.flatMap((a) => [Math.cos(a * rad), Math.sin(a * rad)]);
  const R = mat3(mat3([[1, 0, 0], [0, cx, -sx], [0, sx, cx]], [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]), [[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]);
  const off = Math.max(...R.flatMap((r, i) => r.map((v, j) => Math.abs(v - sent.pose.rotation[i][j]))));
  check(off < 1e-12, `the rotation sent should be Rx·Ry·Rz of (${euler}): off by ${off}: ${JSON.stringify(sent.pose.rotation)}`);
  check(sent.tool === 'standard-pointer' && JSON.stringify(sent.pose.translation) === JSON.stringify(T) && !('markers' in sent), `the body: ${JSON.stringify(sent)}`);
  return { status: resp.status(), sent, body: await resp.json().catch(() => null) };
}

/** Checks the answer shown against the one received: the clamp box, the warnings, ΔT, the residual, the iterations. */
async function correctShown(body, sent) {
  const el = page.getByTestId('correct-clamped');
  await el.waitFor();
  const ids = JSON.parse(await el.getAttribute('data-clamped'));
  const text = (await el.textContent()).trim();
  check(JSON.stringify(ids) === JSON.stringify(body.clamped_markers), `the panel lists ${JSON.stringify(ids)}, the answer ${JSON.stringify(body.clamped_markers)}`);
  check(ids.length ? ids.every((id) => text.includes(id)) : /no marker/i.test(text), `the clamp box should write out the ids or say none: "${text}"`);
  const warnings = await page.locator('[data-testid="correct-warnings"] li').allTextContents();
  check(JSON.stringify(warnings) === JSON.stringify(body.warnings), `the warnings should be shown: ${JSON.stringify(warnings)} vs ${JSON.stringify(body.warnings)}`);
  const dT = Math.hypot(...body.pose.translation.map((v, i) => v - sent.pose.translation[i]));
  const shownDT = Number(await page.getByTestId('correct-dt').getAttribute('data-value'));
  check(Math.abs(shownDT - dT) < 1e-9, `|ΔT| shown ${shownDT}, from the answer ${dT}`);
  const residual = await page.getByTestId('correct-residual').getAttribute('data-value');
  check(body.pose_residual_mm == null ? residual === '' : Number(residual) === body.pose_residual_mm, `the pose residual shown ${residual}, answered ${body.pose_residual_mm}`);
  check((await page.getByTestId('correct-iterations').textContent()) === String(body.iterations), 'the iterations should be shown');
  check((await page.getByTestId('correct-converged').getAttribute('data-value')) === String(body.converged), 'converged should be shown');
  const rows = await page.locator('[data-testid="correct-pose-rotation"] tbody tr').count();
  check(rows === 3, `the corrected rotation should be shown as 3 rows, got ${rows}`);
  return { ids, dT, warnings };
}
/**
 * A `json` pose session of a tool spun about its shaft `a` (tool frame, unit)
 * through ±`halfRangeDeg`, its tip `p` (tool frame) held at `q` (tracker
 * frame): R_i = R_0 · Rot(a, θ_i), T_i = q − R_i p. A 1e-7 rad wobble about
 * a perpendicular, alternating in sign, keeps the residual noise above zero
 * without moving the axis (second order: ~1e-14).
 */
function spinRecording(a, p, q, { halfRangeDeg = 60, poses = 41 } = {}) {
  const rad = Math.PI / 180;
  const R0 = mat3(rot([1, 0, 0], 20 * rad), rot([0, 1, 0], -15 * rad));
  const b = normalize([a[1], -a[0], 0].some((x) => x) ? [a[1], -a[0], 0] : [1, 0, 0]);
  const frames = Array.from({ length: poses }, (_, i) => {
    const theta = (-halfRangeDeg + (2 * halfRangeDeg * i) / (poses - 1)) * rad;
    const R = mat3(mat3(R0, rot(a, theta)), rot(b, (i % 2 ? 1 : -1) * 1e-7));
    const T = [0, 1, 2].map((k) => q[k] - (R[k][0] * p[0] + R[k][1] * p[1] + R[k][2] * p[2]));
    return { t: i / 30, matrix: [[...R[0], T[0]], [...R[1], T[1]], [...R[2], T[2]], [0, 0, 0, 1]] };
  });
  return { kind: 'poses', frame_rate_hz: 30, frames };
}

// ---------- the server ----------
let mock = null;
let base = process.env.TRACKERR_URL?.replace(/\/$/, '');
const mode = base ? 'real' : 'mock';
let token = process.env.TRACKERR_TOKEN ?? '';
async function startMock() {
  if (!fs.existsSync(path.resolve(here, '..', 'dist', 'index.html'))) throw new Error('dist/ is not built: run `npm run build` first');
  token ||= 'e2e-mock-token';
  mock = spawn(process.execPath, [path.join(here, 'mock-server.mjs'), '--port', '0', '--token', token], { stdio: ['ignore', 'pipe', 'inherit'] });
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error('the mock server did not start')), 10_000);
    mock.stdout.on('data', (d) => {
      const m = String(d).match(/listening on (http:\/\/\S+)/);
      if (m) {
        clearTimeout(timer);
        resolve(m[1]);
      }
    });
    mock.on('exit', (c) => reject(new Error(`the mock server exited (${c})`)));
  });
}

/** Direct API calls (to learn what the server has, and to seed extra results in mock mode). */
async function apiCall(method, p, body) {
  const res = await fetch(`${base}/api/v1${p}`, {
    method,
    headers: { 'Content-Type': 'application/json', ...(token ? { Authorization: `Bearer ${token}` } : {}) },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const text = await res.text();
  let json = null;
  try {
    json = JSON.parse(text);
  } catch {
    /* not JSON */
  }
  return { status: res.status, json };
}

/** Enters the token if the app's 401 dialog is open. */
async function answerTokenDialog() {
  const input = page.getByTestId('token-input');
  if (await input.isVisible().catch(() => false)) {
    check(token, 'the server asks for a token: set TRACKERR_TOKEN');
    await input.fill(token);
    await page.getByTestId('token-save').click();
    return true;
  }
  return false;
}

/** Waits for a plot container to be drawn by Plotly; returns its traces' summary. */
async function plotted(testid, timeout = 30_000) {
  const el = page.getByTestId(testid).first();
  await el.waitFor({ state: 'visible', timeout });
  await page.waitForFunction((id) => document.querySelector(`[data-testid="${id}"]`)?.getAttribute('data-plotted') === 'true', testid, { timeout });
  const traces = await el.evaluate((gd) =>
    gd.data.map((t) => {
      const v = (t.type === 'heatmap' ? t.z.flat() : t.type === 'bar' ? t.y ?? [] : t.x ?? []).filter((x) => x !== null); // a bar chart's x may be categories
      return { type: t.type, name: t.name, n: v.length, finite: v.filter((x) => typeof x === 'number' && Number.isFinite(x)).length };
    }),
  );
  check(traces.some((t) => t.finite > 0), `${testid} has no finite data: ${JSON.stringify(traces)}`);
  return traces;
}

/**
 * Checks the reproduce_paper view's figures against the job's result: each
 * plot's lines carry the claim's own `figures` (R3: 22 → 3 seen, measured,
 * R4's corrected and one line per model; R5: a mean per model; R6: four lines
 * over the obscured IREDs; R7: flat and bumpy over the distances), and the
 * captions quote R4's drop, R6's gap at 6 and R7's first distance. Tolerates
 * the older server's R4 keys (mean_<lo>_to_<hi>_*) and R7 without
 * within_15_percent_at_0.
 */
async function checkReproduceView(result) {
  const figs = Object.fromEntries((result.claims ?? []).map((c) => [c.id, c.figures ?? {}]));
  const traces = async (testid) =>
    page.getByTestId(testid).evaluate((gd) => gd.data.map((t) => ({ name: t.name, x: Array.from(t.x ?? []), y: Array.from(t.y ?? []) })));
  const caption = async (key) => (await page.getByTestId(`caption-reproduce-${key}`).textContent()) ?? '';
  const r3 = await traces('plot-reproduce-r3');
  const counts = figs.R3.visible_counts;
  check(counts?.length === 20 && counts[0] === 22 && counts[19] === 3, `R3 visible_counts should run 22 → 3: ${JSON.stringify(counts)}`);
  const measured = r3.find((t) => t.name === 'measured');
  check(JSON.stringify(measured?.x) === JSON.stringify(counts) && JSON.stringify(measured?.y) === JSON.stringify(figs.R3.measured_e_cal_mm), 'R3 plot: the measured line should be the claim\'s measured_e_cal_mm over visible_counts');
  check(JSON.stringify(r3.find((t) => t.name === 'corrected (R4)')?.y) === JSON.stringify(figs.R4.corrected_e_cal_mm), "R3 plot: the corrected line should be R4's corrected_e_cal_mm");
  for (const m of figs.R3.models ?? []) check(JSON.stringify(r3.find((t) => t.name === m.label)?.y) === JSON.stringify(m.e_cal_mm), `R3 plot: no line for the model ${m.label}`);
  const r5 = await traces('plot-reproduce-r5');
  check(JSON.stringify(r5[0]?.y) === JSON.stringify(figs.R5.models.map((m) => m.e_cal_mm.mean)), 'R5 plot: the mean E_cal per model');
  check(JSON.stringify(r5[1]?.y) === JSON.stringify(figs.R5.models.map((m) => m.pts_rms_mm.mean)), 'R5 plot: the mean PTS RMS per model');
  const r6 = await traces('plot-reproduce-r6');
  check(r6.length === 4 && r6.every((t) => t.x.length === figs.R6.rows.length), `R6 plot: four lines over ${figs.R6.rows.length} obscured counts: ${JSON.stringify(r6.map((t) => [t.name, t.x.length]))}`);
  const r7 = await traces('plot-reproduce-r7');
  check(r7.length === 2 && r7.every((t) => t.x.length === figs.R7.points.length && t.x.at(-1) === 30), `R7 plot: flat and bumpy over 0–30 mm: ${JSON.stringify(r7.map((t) => [t.name, t.x.length]))}`);
  const c3 = await caption('r3');
  check(c3.includes(`${Number(figs.R4.drop_percent.toPrecision(3))} %`), `R3/R4 caption should quote R4's drop ${figs.R4.drop_percent}: ${c3}`);
  check(/over \d+–\d+ seen/.test(c3), `R3/R4 caption should name R4's visible range: ${c3}`);
  const c5 = await caption('r5');
  check(c5.includes(`${Number(figs.R5.ratio_two_component_to_model3.toPrecision(3))}×`), `R5 caption should quote the ratio: ${c5}`);
  const c6 = await caption('r6');
  check(c6.includes(`${Number(figs.R6.gap_at_6_mm.toPrecision(3))} mm`), `R6 caption should quote the gap at 6: ${c6}`);
  const c7 = await caption('r7');
  const cross = figs.R7.first_distance_flat_below_mm;
  check(cross == null || c7.includes(`first at ${cross} mm`), `R7 caption should quote the first distance flat is below: ${c7}`);
  check(typeof figs.R7.within_15_percent_at_0 !== 'boolean' || c7.includes('within 15 %'), `R7 caption should say whether 0 mm is within 15 %: ${c7}`);
  return `R3 ${r3.length} lines over ${counts.length} counts, R5 ${r5[0].y.length} models, R6 ${r6.length} lines, R7 ${r7.length} lines; captions checked`;
}

async function waitJobRow(id, timeout = JOB_TIMEOUT, onRunning = null) {
  const row = page.getByTestId(`job-${id}`);
  await row.waitFor({ timeout: 10_000 });
  const seen = new Set();
  const t0 = Date.now();
  for (;;) {
    const status = await row.getAttribute('data-status');
    if (status === 'running' && !seen.has('running') && onRunning) await onRunning();
    seen.add(status);
    if (['succeeded', 'failed', 'cancelled'].includes(status)) return { status, seen: [...seen], row };
    check(Date.now() - t0 < timeout, `job ${id} still ${status} after ${timeout} ms`);
    await page.waitForTimeout(100);
  }
}

/**
 * Checks the pivot result view against the job's result: the per-pose
 * residual plot (inliers and outliers, x = pose or session frame, the PTS RMS
 * line), the summary counts, and the predicted error or the reason it is missing.
 */
async function checkPivotView(result) {
  const traces = await plotted('plot-pivot-residuals');
  check(traces.length === 2, `expected an inliers and an outliers trace, got ${JSON.stringify(traces)}`);
  const drawn = await page.getByTestId('plot-pivot-residuals').evaluate((gd) => ({
    data: gd.data.map((t) => ({ name: t.name, x: [...t.x], y: [...t.y], pose: [...t.customdata], symbol: t.marker?.symbol })),
    line: (gd.layout.shapes ?? []).find((sh) => sh.type === 'line' && sh.y0 === sh.y1)?.y0,
  }));
  const [inl, out] = drawn.data;
  const n = result.residuals_mm.length;
  check(inl.pose.length + out.pose.length === n, `drawn ${inl.pose.length} + ${out.pose.length} poses, the result has ${n} residuals`);
  check(inl.pose.length === result.inliers.length && out.pose.length === result.outliers.length, `drawn ${inl.pose.length} inliers / ${out.pose.length} outliers, the result ${result.inliers.length} / ${result.outliers.length}`);
  check(out.symbol === 'x', `outliers should be drawn as crosses, got ${out.symbol}`);
  for (const t of [inl, out]) {
    t.pose.forEach((i, k) => {
      check(Math.abs(t.y[k] - result.residuals_mm[i]) < 1e-12, `pose ${i}: drawn ${t.y[k]}, residuals_mm ${result.residuals_mm[i]}`);
      const x = result.pose_frames?.length === n ? result.pose_frames[i] : i;
      check(t.x[k] === x, `pose ${i} drawn at x = ${t.x[k]}, expected ${x}`);
    });
  }
  const rms = Math.sqrt(inl.y.reduce((a, v) => a + v * v, 0) / inl.y.length);
  check(Math.abs(rms / result.pts_rms_mm - 1) < 1e-3, `RMS of the drawn inliers ${rms} differs from the result's pts_rms_mm ${result.pts_rms_mm}`);
  check(drawn.line != null && Math.abs(drawn.line - result.pts_rms_mm) < 1e-12, `the PTS RMS line is at ${drawn.line}, pts_rms_mm ${result.pts_rms_mm}`);
  const count = (id) => page.getByTestId(id).textContent().then(Number);
  check((await count('pivot-outliers')) === result.outliers.length, `the summary's outliers count differs from the result's ${result.outliers.length}`);
  check((await count('pivot-inliers')) === result.inliers.length, `the summary's inliers count differs from the result's ${result.inliers.length}`);
  check((await page.getByTestId('pivot-method').textContent()).startsWith(result.method), `the summary should name the method ${result.method}`);
  let predicted;
  if (result.predicted_error) {
    const summary = await page.getByTestId('pivot-predicted-summary').textContent();
    check(summary === result.predicted_error.summary, `the predicted error's summary should be shown: ${summary}`);
    const factor = await page.getByTestId('pivot-understatement').textContent();
    check(factor.includes('×'), `the understatement factor should be shown: ${factor}`);
    if (result.predicted_error.monte_carlo) await page.getByTestId('pivot-monte-carlo').waitFor({ timeout: 5_000 });
    predicted = `predicted RMS ${result.predicted_error.rms_mm.toFixed(4)} mm, understated ${factor}`;
  } else {
    const why = await page.getByTestId('pivot-predicted-unavailable').textContent();
    check(!result.predicted_error_unavailable || why.includes(result.predicted_error_unavailable), `the reason should be shown: ${why}`);
    predicted = `no prediction: "${why.slice(0, 60)}"`;
  }
  return `${n} poses (${result.outliers.length} outliers), RMS ${rms.toFixed(4)} mm = pts_rms_mm; ${predicted}`;
}

// ---------- the run ----------
const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'trackerr-e2e-'));
let context;
let exitCode = 1;
try {
  if (!base) base = await startMock();
  console.log(`trackerr web client e2e — ${mode} server at ${base}`);
  context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: process.env.CHROMIUM ?? '/usr/bin/chromium',
    headless: !process.env.E2E_HEADED,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'],
    viewport: { width: 1400, height: 900 },
    acceptDownloads: true,
  });
  page = context.pages()[0] ?? (await context.newPage());
  const pageErrors = [];
  page.on('pageerror', (e) => pageErrors.push(e.message));
  page.setDefaultTimeout(15_000);

  const tracker = `e2e-${Date.now().toString(36)}`;
  let sessionId = null;
  let jobId = null;

  const opened = await step('open / and see the app shell (Trackers page)', async () => {
    const res = await page.goto(`${base}/`);
    check(res?.ok(), `GET / answered ${res?.status()}`);
    await page.getByTestId('nav-trackers').waitFor();
    await page.getByTestId('page-trackers').waitFor();
    const asked = await page.getByTestId('token-input').waitFor({ timeout: 2000 }).then(() => true, () => false);
    if (asked) {
      await answerTokenDialog();
      await page.getByTestId('tracker-list').waitFor();
      return 'answered the 401 token dialog';
    }
    await page.getByTestId('tracker-list').waitFor();
  });
  if (!opened) throw new Error('the app does not open');

  await step('a bad tracker name shows the 422 field error at the name field', async () => {
    await page.getByTestId('tracker-name').fill('bad name!');
    // The input has a pattern: bypass the browser's own validation to see the server's answer.
    await page.evaluate(() => document.querySelector('[data-testid="tracker-form"]').setAttribute('novalidate', ''));
    await page.getByTestId('tracker-create').click();
    const slot = page.locator('[data-testid="tracker-form"] [data-field-error="name"]');
    await page.waitForFunction(() => document.querySelector('[data-testid="tracker-form"] [data-field-error="name"]')?.textContent.trim());
    return `"${(await slot.textContent()).trim().slice(0, 60)}"`;
  });

  await step(`create tracker ${tracker}`, async () => {
    await page.getByTestId('tracker-name').fill(tracker);
    await page.getByTestId('tracker-create').click();
    await page.waitForURL((u) => u.hash === `#/trackers/${tracker}`);
    await page.getByTestId('tracker-detail').waitFor();
    await page.getByTestId(`tracker-${tracker}`).waitFor();
    // The detail box is drawn before its model request returns: wait for the answer, do not sample it.
    const noModel = await page.getByTestId('no-active-model').waitFor({ timeout: 10_000 }).then(() => true, () => false);
    check(noModel, 'a new tracker should show the "no active model" empty state');
    await shot('trackers');
    return 'listed, detail shows the empty model state';
  });

  await step('Trackers: Predict error — the pointer tilted to φ ≈ 70° has all six IREDs clamped, at (−20, 10, 15)° none', async () => {
    await page.goto(`${base}/#/trackers/${tracker}`);
    await page.getByTestId('predict-panel').waitFor();
    await page.locator('[data-testid="predict-tool"] option[value="standard-pointer"]').waitFor({ state: 'attached' });
    await page.getByTestId('predict-tool').selectOption('standard-pointer');
    // A new tracker has no active model: the builtin is the default, the active option is off.
    check((await page.getByTestId('predict-model').inputValue()) === 'builtin', 'without an active model the builtin model should be chosen');
    check(await page.locator('[data-testid="predict-model"] option[value="active"]').isDisabled(), 'the active-model option should be disabled without one');
    const T = await Promise.all(['x', 'y', 'z'].map((a) => page.getByTestId(`predict-t-${a}`).inputValue().then(Number)));
    check(JSON.stringify(T) === JSON.stringify([-235, -140, -2200]), `the translation should default to (−235, −140, −2200): ${T}`);
    const rad = Math.PI / 180;
    const Rx = (a) => [[1, 0, 0], [0, Math.cos(a), -Math.sin(a)], [0, Math.sin(a), Math.cos(a)]];
    const Ry = (a) => [[Math.cos(a), 0, Math.sin(a)], [0, 1, 0], [-Math.sin(a), 0, Math.cos(a)]];
    const Rz = (a) => [[Math.cos(a), -Math.sin(a), 0], [Math.sin(a), Math.cos(a), 0], [0, 0, 1]];
    const predictAt = async (euler, visible = '') => {
      for (const [i, a] of ['x', 'y', 'z'].entries()) await page.getByTestId(`predict-euler-${a}`).fill(String(euler[i]));
      await page.getByTestId('predict-visible').fill(visible);
      const [resp] = await Promise.all([page.waitForResponse((r) => r.url().endsWith('/api/v1/predict') && r.request().method() === 'POST'), page.getByTestId('predict-submit').click()]);
      const sent = resp.request().postDataJSON();
      const R = mat3(mat3(Rx(euler[0] * rad), Ry(euler[1] * rad)), Rz(euler[2] * rad));
      const off = Math.max(...R.flatMap((r, i) => r.map((v, j) => Math.abs(v - sent.pose.rotation[i][j]))));
      check(off < 1e-12, `the rotation sent should be Rx·Ry·Rz of (${euler}): off by ${off}: ${JSON.stringify(sent.pose.rotation)}`);
      check(sent.tool === 'standard-pointer' && sent.model?.builtin === 'paper-table3' && JSON.stringify(sent.pose.translation) === JSON.stringify([-235, -140, -2200]), `the body: ${JSON.stringify(sent)}`);
      return { status: resp.status(), body: await resp.json().catch(() => null) };
    };
    const shown = async () => {
      const el = page.getByTestId('predict-clamped');
      await el.waitFor();
      return { ids: JSON.parse(await el.getAttribute('data-clamped')), text: (await el.textContent()).trim(), warnings: await page.locator('[data-testid="predict-warnings"] li').allTextContents() };
    };
    const six = ['P1', 'P2', 'P3', 'P4', 'P5', 'P6'];
    // Tilted: the IREDs face φ ≈ 70°, outside the ±60° domain.
    const tilted = await predictAt([-70, 0, 15]);
    check(tilted.status === 200, `POST /predict answered ${tilted.status}: ${JSON.stringify(tilted.body)}`);
    check(JSON.stringify([...tilted.body.clamped_markers].sort()) === JSON.stringify(six), `all six IREDs should be clamped at (−70, 0, 15)°: ${JSON.stringify(tilted.body.clamped_markers)}`);
    let s = await shown();
    check(JSON.stringify(s.ids) === JSON.stringify(tilted.body.clamped_markers), `the panel lists ${JSON.stringify(s.ids)}, the answer ${JSON.stringify(tilted.body.clamped_markers)}`);
    check(six.every((id) => s.text.includes(id)), `the clamped ids should be written out: "${s.text}"`);
    check(tilted.body.warnings.length > 0 && JSON.stringify(s.warnings) === JSON.stringify(tilted.body.warnings), `the warnings should be shown: ${JSON.stringify(s.warnings)} vs ${JSON.stringify(tilted.body.warnings)}`);
    const tip = tilted.body.targets.tip;
    check(tip && Number(await page.getByTestId('predict-rms-tip').getAttribute('data-value')) === tip.rms_mm, `the tip's RMS should be shown: ${JSON.stringify(tip)}`);
    await shot('trackers-predict-clamped');
    const clampedNote = `(−70, 0, 15)°: ${s.ids.join(' ')} clamped, tip RMS ${tip.rms_mm.toFixed(3)} mm, "${s.warnings[0].slice(0, 50)}…"`;
    // Inside the domain: none.
    const inside = await predictAt([-20, 10, 15]);
    check(inside.status === 200, `POST /predict answered ${inside.status}: ${JSON.stringify(inside.body)}`);
    check(inside.body.clamped_markers.length === 0, `no marker should be clamped at (−20, 10, 15)°: ${JSON.stringify(inside.body.clamped_markers)}`);
    s = await shown();
    check(s.ids.length === 0 && /no marker/i.test(s.text) && s.warnings.length === 0, `the panel should say none was clamped: "${s.text}", warnings ${JSON.stringify(s.warnings)}`);
    await shot('trackers-predict');
    // Too few visible markers: the 422's field error at the visible-markers field, and no stale answer.
    const few = await predictAt([-20, 10, 15], 'P1, P2');
    check(few.status === 422, `two visible markers should be refused with 422, got ${few.status}`);
    await page.waitForFunction(() => document.querySelector('[data-testid="predict-form"] [data-field-error="visible"]')?.textContent.trim());
    const err = (await page.locator('[data-testid="predict-form"] [data-field-error="visible"]').textContent()).trim();
    check((await page.getByTestId('predict-clamped').count()) === 0, 'the previous answer should be gone after an error');
    await shot('trackers-predict-refused');
    await page.getByTestId('predict-visible').fill('');
    return `${clampedNote}; (−20, 10, 15)°: none, tip RMS ${inside.body.targets.tip.rms_mm.toFixed(3)} mm; "P1, P2" refused at the field: "${err.slice(0, 60)}"`;
  });

  await step(
    'Trackers: Correct a pose without an active model shows the 404 "no active model"',
    async () => {
      await page.goto(`${base}/#/trackers/${tracker}`);
      await page.getByTestId('correct-panel').waitFor();
      const r = await correctAt([-20, 10, 15]);
      check(r.status === 404, `a tracker without an active model should be refused with 404, got ${r.status}: ${JSON.stringify(r.body)}`);
      await page.waitForFunction(() => document.querySelector('[data-testid="correct-form"] [data-form-error]')?.textContent.trim());
      const shown = (await page.locator('[data-testid="correct-form"] [data-form-error]').textContent()).trim();
      check(r.body?.detail && shown.includes(r.body.detail), `the problem's detail "${r.body?.detail}" should be shown: "${shown}"`);
      check((await page.getByTestId('correct-clamped').count()) === 0, 'no answer should be shown');
      await shot('trackers-correct-no-model');
      return `404 shown: "${shown.slice(0, 60)}"`;
    },
    { optional: mode === 'real' },
  );

  await step('Tools: the canonical composite tool is plotted in 3-D', async () => {
    await page.getByTestId('nav-tools').click();
    await page.getByTestId('tool-composite').click();
    await page.waitForURL((u) => u.hash === '#/tools/composite');
    const traces = await plotted('plot-tool');
    const markers = traces.find((t) => t.name === 'markers');
    const normals = traces.find((t) => t.name === 'normals');
    check(markers?.type === 'scatter3d' && markers.n === 22, `expected 22 active markers in a scatter3d, got ${JSON.stringify(traces)}`);
    check(normals?.n === 44, `expected 22 normals as line segments (44 end points), got ${normals?.n}`);
    await shot('tools');
    return `${markers.n} markers, ${normals.n / 2} normals, ${traces.length} traces`;
  });

  await step('Tools: upload a tool (a refused one first), see it listed and plotted', async () => {
    const name = `${tracker}-probe`;
    const markers = [[0, 0, 0], [50, 0, 0], [0, 40, 0], [25, 20, 10]].map((position, i) => ({ id: `M${i + 1}`, position, normal: [0, 0, 1] }));
    await page.getByTestId('tool-upload-open').click();
    await page.getByTestId('tool-json').fill(JSON.stringify({ name, markers: markers.slice(0, 2) }));
    await page.getByTestId('tool-upload').click();
    await page.waitForFunction(() => {
      const f = document.querySelector('[data-testid="tool-form"]');
      return f.querySelector('[data-field-error="tool"]').textContent.trim() || f.querySelector('[data-form-error]').textContent.trim();
    });
    const refused = (await page.locator('[data-testid="tool-form"] .field-error, [data-testid="tool-form"] .form-error').allTextContents()).join(' ').trim();
    await page.getByTestId('tool-json').fill(JSON.stringify({ name, description: 'e2e probe', markers, tip: [0, -100, 0] }));
    await page.getByTestId('tool-upload').click();
    await page.waitForURL((u) => u.hash === `#/tools/${name}`);
    const traces = await plotted('plot-tool');
    check(traces.find((t) => t.name === 'markers')?.n === 4, `expected 4 markers plotted: ${JSON.stringify(traces)}`);
    check((await page.getByTestId(`tool-${name}`).locator('xpath=../..').textContent()).includes('uploaded'), 'the new tool should be listed as uploaded');
    return `2-marker tool refused ("${refused.slice(0, 60)}"), ${name} stored and plotted`;
  });

  // The mock has no .rom reader: this one needs the real server.
  if (mode === 'real') await step('Tools: an NDI .rom file (a damaged one first) becomes a tool with its NDI metadata', async () => {
    const rom = fs.readFileSync(path.resolve(here, '..', '..', 'testdata', 'ndi-rom', '8700340.rom'));
    const damaged = Buffer.from(rom);
    damaged[100] ^= 0x40; // the checksum no longer matches
    const name = `${tracker}-stylus`;
    await page.getByTestId('tool-rom-open').click();
    await page.getByTestId('tool-rom-file').setInputFiles({ name: '8700340.rom', mimeType: 'application/octet-stream', buffer: damaged });
    check((await page.getByTestId('tool-rom-name').inputValue()) === '8700340', 'the name should default to the file stem');
    await page.getByTestId('tool-rom-name').fill(name);
    await page.getByTestId('tool-rom-upload').click();
    await page.waitForFunction(() => document.querySelector('[data-testid="tool-rom-form"] [data-field-error="file"]').textContent.trim());
    const refused = (await page.locator('[data-testid="tool-rom-form"] [data-field-error="file"]').textContent()).trim();
    check(/checksum/i.test(refused), `a damaged .rom should be refused at the file field for its checksum: "${refused}"`);
    await page.getByTestId('tool-rom-file').setInputFiles({ name: '8700340.rom', mimeType: 'application/octet-stream', buffer: rom });
    await page.getByTestId('tool-rom-upload').click();
    await page.waitForURL((u) => u.hash === `#/tools/${name}`);
    const meta = await page.getByTestId('tool-meta').textContent();
    check(meta.includes('90') && meta.includes('NDI') && meta.includes('8700340'), `the tool should show its .rom metadata: "${meta}"`);
    const traces = await plotted('plot-tool');
    check(traces.find((t) => t.name === 'markers')?.n === 4, `expected the stylus's 4 markers plotted: ${JSON.stringify(traces)}`);
    await shot('tools-rom');
    return `damaged file refused ("${refused.slice(0, 60)}"), ${name} stored with its NDI metadata and plotted`;
  });

  const uploaded = await step('Sessions: upload a 30-pose csv-poses session', async () => {
    await page.goto(`${base}/#/sessions?tracker=${tracker}`);
    await answerTokenDialog();
    await page.getByTestId('session-form').waitFor();
    // A broken file first: the error must appear at the file field.
    await page.getByTestId('session-file').setInputFiles({ name: 'broken.csv', mimeType: 'text/csv', buffer: Buffer.from(csvPoses().replace(/\n1,[^\n]*/, '\n1,0.033,1,2')) });
    await page.getByTestId('session-tool').selectOption('standard-pointer');
    await page.waitForFunction(() => document.querySelector('[data-testid="session-format"]').value === 'csv-poses');
    await page.getByTestId('session-upload').click();
    await page.waitForFunction(() => {
      const f = document.querySelector('[data-testid="session-form"]');
      return f.querySelector('[data-field-error="file"]').textContent.trim() || f.querySelector('[data-form-error]').textContent.trim();
    });
    const fileErr = (await page.locator('[data-testid="session-form"] [data-field-error="file"]').textContent()).trim();
    const general = (await page.locator('[data-testid="session-form"] [data-form-error]').textContent()).trim();
    check(!/not found|no route/i.test(general), `the sessions endpoint is missing on this server: ${general}`);
    check(fileErr, `a broken CSV should be reported at the file field; got "${general}"`);
    await shot('sessions-upload-error');
    // Now the good file, dropped onto the drop zone.
    const dataTransfer = await page.evaluateHandle((text) => {
      const dt = new DataTransfer();
      dt.items.add(new File([text], 'pivot-30.csv', { type: 'text/csv' }));
      return dt;
    }, csvPoses());
    await page.getByTestId('dropzone').dispatchEvent('drop', { dataTransfer });
    await page.getByTestId('dropzone').getByText('pivot-30.csv').waitFor();
    await page.getByTestId('session-upload').click();
    await page.waitForURL((u) => /^#\/sessions\/\d+$/.test(u.hash), { timeout: 30_000 });
    sessionId = Number(new URL(page.url()).hash.split('/')[2]);
    await page.getByTestId('session-title').waitFor();
    const stats = await page.getByTestId('session-stats').waitFor({ timeout: 10_000 }).then(() => true, () => false);
    check(stats, 'a stored session should show its statistics table');
    await shot('sessions');
    return `session #${sessionId} (dropped); broken file refused at the file field ("${fileErr.slice(0, 50)}"); stats table shown`;
  });

  const started =
    uploaded &&
    (await step('Jobs: start pivot_calibration from the Jobs page', async () => {
      await page.getByTestId('start-pivot').click();
      await page.getByTestId('job-form').waitFor();
      check((await page.getByTestId('job-kind').inputValue()) === 'pivot_calibration', 'the kind should be prefilled');
      const prefilled = await page.getByTestId('job-params').inputValue();
      const params = JSON.parse(prefilled);
      check(params.session === sessionId, `params should name session ${sessionId}: ${prefilled}`);
      // Parameters that cannot run are refused before queuing, and said so in the form.
      await page.getByTestId('job-params').fill('{"session": "not-a-session"}');
      await page.getByTestId('job-start').click();
      await page.waitForFunction(() => {
        const f = document.querySelector('[data-testid="job-form"]');
        return f.querySelector('[data-field-error="params"]').textContent.trim() || f.querySelector('[data-form-error]').textContent.trim();
      });
      const refused = (await page.locator('[data-testid="job-form"] .field-error, [data-testid="job-form"] .form-error').allTextContents()).join(' ').trim();
      await page.getByTestId('job-params').fill(prefilled);
      const [resp] = await Promise.all([page.waitForResponse((r) => r.url().endsWith('/api/v1/jobs') && r.request().method() === 'POST'), page.getByTestId('job-start').click()]);
      check(resp.status() === 202, `POST /jobs answered ${resp.status()}: ${(await resp.text()).slice(0, 200)}`);
      jobId = (await resp.json()).id;
      await page.getByTestId(`job-${jobId}`).waitFor();
      return `job #${jobId}; bad params refused: "${refused.slice(0, 60)}"`;
    }));

  const succeeded =
    started &&
    (await step('Jobs: live progress until the job succeeds', async () => {
      let shotTaken = false;
      const { status, seen } = await waitJobRow(jobId, JOB_TIMEOUT, async () => {
        await page.waitForTimeout(300);
        await shot('jobs');
        shotTaken = true;
      });
      if (!shotTaken) await shot('jobs');
      check(status === 'succeeded', `job ${jobId} ended ${status}: ${await page.getByTestId(`job-${jobId}`).textContent()}`);
      return `statuses seen in the row: ${seen.join(' → ')}`;
    }));

  if (succeeded)
    await step('Results: the per-pose residuals of the pivot calibration', async () => {
      await page.getByTestId(`result-${jobId}`).click();
      await page.waitForURL((u) => u.hash === `#/results/${jobId}`);
      const result = (await apiCall('GET', `/jobs/${jobId}/result`)).json;
      check(result.residuals_mm?.length === 30, `expected 30 residuals (one per pose), got ${result.residuals_mm?.length}`);
      const note = await checkPivotView(result);
      await plotted('plot-tip').catch(() => null);
      await shot('results-pivot');
      return note;
    });

  if (succeeded)
    await step('Jobs: a RANSAC pivot calibration set up in the form (only its settings sent)', async () => {
      await page.goto(`${base}/#/jobs?kind=pivot_calibration&session=${sessionId}`);
      await page.getByTestId('pivot-options').waitFor();
      const params = async () => JSON.parse(await page.getByTestId('job-params').inputValue());
      await page.getByTestId('pivot-method').selectOption('iterative');
      await page.getByTestId('iterative-k-sigma').fill('2.5');
      await page.getByTestId('iterative-k-sigma').dispatchEvent('change');
      let p = await params();
      check(p.method === 'iterative' && p.iterative?.k_sigma === 2.5 && !('ransac' in p), `iterative settings expected: ${JSON.stringify(p)}`);
      await page.getByTestId('pivot-method').selectOption('ransac');
      await page.getByTestId('ransac-threshold').fill('3');
      await page.getByTestId('ransac-threshold').dispatchEvent('change');
      await page.getByTestId('predict-samples').fill('50');
      await page.getByTestId('predict-samples').dispatchEvent('change');
      p = await params();
      check(p.method === 'ransac' && p.ransac?.threshold_mm === 3 && !('iterative' in p) && p.predict_samples === 50, `ransac settings expected: ${JSON.stringify(p)}`);
      // predict_samples is new on the server: leave it out of the run.
      await page.getByTestId('predict-samples').fill('');
      await page.getByTestId('predict-samples').dispatchEvent('change');
      p = await params();
      check(!('predict_samples' in p) && p.session === sessionId, `predict_samples should be gone: ${JSON.stringify(p)}`);
      const [resp] = await Promise.all([page.waitForResponse((r) => r.url().endsWith('/api/v1/jobs') && r.request().method() === 'POST'), page.getByTestId('job-start').click()]);
      check(resp.status() === 202, `POST /jobs answered ${resp.status()}: ${(await resp.text()).slice(0, 300)}`);
      const id = (await resp.json()).id;
      const { status } = await waitJobRow(id);
      check(status === 'succeeded', `the RANSAC job ended ${status}: ${await page.getByTestId(`job-${id}`).textContent()}`);
      await page.getByTestId(`result-${id}`).click();
      await page.waitForURL((u) => u.hash === `#/results/${id}`);
      const result = (await apiCall('GET', `/jobs/${id}/result`)).json;
      check(result.method === 'ransac' && result.ransac?.threshold_mm === 3, `the result should be of RANSAC with a 3 mm threshold: ${JSON.stringify({ method: result.method, ransac: result.ransac })}`);
      const note = await checkPivotView(result);
      await shot('results-pivot-ransac');
      return `job #${id}: ${note}`;
    });

  if (uploaded)
    await step(
      'Results: spin calibration — axis and stored tool',
      async () => {
        const a = normalize([0.1, 1, -0.05]); // the shaft, tool frame: from the tip towards the origin
        const tip = [0, -130, 0]; // standard-pointer's tip
        const up = await apiCall('POST', `/trackers/${tracker}/sessions?tool=standard-pointer&format=json`, spinRecording(a, tip, [-235, -140, -2206]));
        check(up.status === 201, `the spin recording was refused (${up.status}): ${up.json?.detail ?? JSON.stringify(up.json)}`);
        const spinSession = up.json.id;
        // The form: only one of pivot_job and tip is written.
        await page.goto(`${base}/#/jobs?kind=spin_calibration&session=${spinSession}`);
        await page.getByTestId('spin-options').waitFor();
        const params = async () => JSON.parse(await page.getByTestId('job-params').inputValue());
        let p = await params();
        check(p.session === spinSession && !('tip' in p) && !('pivot_job' in p), `the spin form should start with the session and no tip: ${JSON.stringify(p)}`);
        let picked = 'no pivot job to pick';
        if (succeeded && jobId != null) {
          await page.locator(`[data-testid="spin-pivot-job"] option[value="${jobId}"]`).waitFor({ state: 'attached' });
          await page.getByTestId('spin-tip-source').selectOption('pivot_job');
          p = await params();
          check(Number.isInteger(p.pivot_job) && !('tip' in p), `a pivot job and no tip expected: ${JSON.stringify(p)}`);
          await page.getByTestId('spin-pivot-job').selectOption(String(jobId));
          p = await params();
          check(p.pivot_job === jobId, `pivot_job ${jobId} expected: ${JSON.stringify(p)}`);
          picked = `pivot job #${jobId} offered`;
        }
        await page.getByTestId('spin-tip-source').selectOption('tip');
        for (const [k, axis] of ['x', 'y', 'z'].entries()) {
          await page.getByTestId(`spin-tip-${axis}`).fill(String(tip[k]));
          await page.getByTestId(`spin-tip-${axis}`).dispatchEvent('change');
        }
        p = await params();
        check(JSON.stringify(p.tip) === JSON.stringify(tip) && !('pivot_job' in p), `the tip and no pivot job expected: ${JSON.stringify(p)}`);
        const [resp] = await Promise.all([page.waitForResponse((r) => r.url().endsWith('/api/v1/jobs') && r.request().method() === 'POST'), page.getByTestId('job-start').click()]);
        check(resp.status() === 202, `POST /jobs answered ${resp.status()}: ${(await resp.text()).slice(0, 300)}`);
        const id = (await resp.json()).id;
        const { status } = await waitJobRow(id);
        check(status === 'succeeded', `the spin job ended ${status}: ${await page.getByTestId(`job-${id}`).textContent()}`);
        await page.getByTestId(`result-${id}`).click();
        await page.waitForURL((u) => u.hash === `#/results/${id}`);
        // The axis shown, and drawn, is the one the poses were spun about.
        const shown = JSON.parse(await page.getByTestId('spin-axis').getAttribute('data-value'));
        const off = (v) => Math.max(...v.map((x, i) => Math.abs(x - a[i])));
        check(off(shown) < 1e-6, `the view's axis ${JSON.stringify(shown)} differs from the spin axis ${JSON.stringify(a)} by ${off(shown)}`);
        await page.getByTestId('spin-summary').waitFor();
        const unc = await page.getByTestId('spin-uncertainty').textContent();
        check(unc.endsWith('°'), `the uncertainty should be shown in degrees: "${unc}"`);
        await plotted('plot-spin-axis');
        const line = await page.getByTestId('plot-spin-axis').evaluate((gd) => {
          const t = gd.data.find((d) => d.name === 'shaft axis');
          return t && { x: [...t.x], y: [...t.y], z: [...t.z] };
        });
        check(line, 'the plot should draw the shaft axis');
        const d = normalize([line.x[1] - line.x[0], line.y[1] - line.y[0], line.z[1] - line.z[0]]);
        check(off(d) < 1e-6 && Math.hypot(line.x[0] - tip[0], line.y[0] - tip[1], line.z[0] - tip[2]) < 1e-6, `the drawn axis ${JSON.stringify(line)} should start at the tip along ${JSON.stringify(a)}`);
        await shot('results-spin');
        // Store the tool: prefilled name, then a free one (201), the same again (409), a bad one (422).
        await page.getByTestId('spin-store-tool').click();
        const prefilled = await page.getByTestId('spin-store-name').inputValue();
        check(prefilled === 'standard-pointer-tip', `the name should be prefilled <tool>-tip: "${prefilled}"`);
        const store = async (name) => {
          await page.getByTestId('spin-store-name').fill(name);
          const [r] = await Promise.all([page.waitForResponse((x) => x.url().endsWith('/api/v1/tools') && x.request().method() === 'POST'), page.getByTestId('spin-store-submit').click()]);
          await page.waitForFunction((st) => document.querySelector('[data-testid="spin-store-result"]')?.dataset.status === st, String(r.status()));
          return { status: r.status(), text: (await page.getByTestId('spin-store-result').textContent()).trim() };
        };
        const name = `${tracker}-tip`;
        const created = await store(name);
        check(created.status === 201 && created.text.includes(name), `storing ${name}: ${created.status} "${created.text}"`);
        const stored = (await apiCall('GET', `/tools/${name}`)).json;
        check(stored && off(stored.shaft_axis) < 1e-6 && JSON.stringify(stored.tip.map((x) => Math.round(x * 1e6) / 1e6)) === JSON.stringify(tip), `the stored tool should carry the tip and the shaft axis: ${JSON.stringify({ tip: stored?.tip, shaft_axis: stored?.shaft_axis })}`);
        const taken = await store(name);
        check(taken.status === 409 && /taken|exists/i.test(taken.text), `storing ${name} again: ${taken.status} "${taken.text}"`);
        const bad = await store('bad name!');
        check(bad.status === 422 && bad.text.includes('name'), `a bad name: ${bad.status} "${bad.text}"`);
        return `session #${spinSession}, job #${id} (${picked}): axis within ${off(shown).toExponential(1)} of a, uncertainty ${unc}; tool ${name} stored (201), again 409, "bad name!" 422: "${bad.text.slice(0, 60)}"`;
      },
    );

  // The other result views, with jobs started through the API (skip with E2E_EXTRAS=0).
  // Optional against a real server (kinds may not be implemented yet): reported, not fatal.
  if (process.env.E2E_EXTRAS !== '0') {
    const paper = { builtin: 'paper-table3', label: 'two-component' };
    const independent = { inline: { systematic: null, random: { kind: 'normal', covariance: [[0.024 ** 2, 0, 0], [0, 0.023 ** 2, 0], [0, 0, 0.081 ** 2]] } }, label: 'independent (model 3)' };
    const runJob = async (kind, params) => {
      const r = await apiCall('POST', '/jobs', { kind, params });
      check(r.status === 202, `POST /jobs ${kind} answered ${r.status}: ${r.json?.detail ?? JSON.stringify(r.json)}`);
      return r.json.id;
    };
    const waitResult = async (id) => {
      await page.goto(`${base}/#/results/${id}`);
      await page.waitForFunction(() => ['succeeded', 'failed', 'cancelled'].includes(document.querySelector('[data-testid="result-status"]')?.textContent), null, { timeout: JOB_TIMEOUT });
      const status = await page.getByTestId('result-status').textContent();
      check(status === 'succeeded', `job ${id} ${status}: ${(await page.locator('.error').allTextContents()).join(' ')}`);
    };
    const synth = async (tool) => {
      const id = await runJob('synthesize_session', { tracker, tool, truth: { builtin: 'paper-table3' }, motion: { kind: 'pivot', frames: 900 }, seed: 1 });
      await waitResult(id);
      return (await apiCall('GET', `/jobs/${id}/result`)).json.session;
    };
    const opt = { optional: mode === 'real' };
    let pointer = null;
    let composite = null;
    await step(
      'synthesize_session: a pointer and a composite session (900 frames each)',
      async () => {
        pointer = await synth('standard-pointer');
        composite = await synth('composite');
        return `sessions #${pointer} and #${composite}`;
      },
      opt,
    );
    // The mock's sessions from synthesize_session hold no frames: this one needs the real server.
    if (mode === 'real') await step(
      'Results: per-pose residuals of a marker session pivot (x = the session frame of each pose)',
      async () => {
        check(pointer, 'needs the synthesized pointer session');
        const id = await runJob('pivot_calibration', { session: pointer });
        await waitResult(id);
        const result = (await apiCall('GET', `/jobs/${id}/result`)).json;
        check(result.inliers.length === result.frames_used, `${result.inliers.length} inliers, the calibration used ${result.frames_used} frames`);
        check(result.pose_frames?.length === result.residuals_mm.length, 'a marker session result should name the session frame of each pose');
        const note = await checkPivotView(result);
        await shot('results-pivot-markers');
        return note;
      },
      opt,
    );
    const extras = [
      ['fit_error_model', () => ({ tracker, random_session: pointer, systematic_session: composite, activate: true }), ['plot-loo', 'plot-heatmap', 'plot-ellipses']],
      ['simulate_visibility', () => ({ session: composite, models: [paper, independent], correction_model: { builtin: 'paper-table3' }, seed: 1 }), ['plot-visibility']],
      ['simulate_calibration', () => ({ tool: 'standard-pointer', models: [paper, independent], poses: { synthetic: { kind: 'pivot', frames: 2000 } }, n_poses: 100, repeats: 100, seed: 1 }), ['plot-calibration']],
      ['simulate_laparoscope', () => ({ collars: ['collar-flat', 'collar-bumpy'], models: [paper, independent], poses: 1000, obscured: [0, 1, 2, 3, 4, 5, 6], distances_mm: [0, 10, 20, 50, 100, 200], seed: 1 }), ['plot-laparoscope']],
      ['validate_estimation', () => ({ truth: { builtin: 'paper-table3' }, random_tool: 'standard-pointer', systematic_tool: 'composite', seed: 1 }), []],
      ['reproduce_paper', () => ({ quick: true, seed: 1 }), ['plot-reproduce-r3', 'plot-reproduce-r5', 'plot-reproduce-r6', 'plot-reproduce-r7']],
    ];
    for (const [kind, params, plots] of extras) {
      await step(
        `Results: ${kind} drawn`,
        async () => {
          check(!kind.startsWith('fit') && !kind.endsWith('visibility') || composite, 'needs the synthesized sessions');
          const id = await runJob(kind, params());
          await waitResult(id);
          const drawn = [];
          for (const p of plots) drawn.push(`${p}: ${(await plotted(p)).length} traces`);
          if (kind === 'reproduce_paper') {
            await page.getByTestId('claims').waitFor();
            drawn.push(await checkReproduceView((await apiCall('GET', `/jobs/${id}/result`)).json));
          }
          await shot(`results-${kind.replace(/_/g, '-')}`);
          return drawn.join(', ') || 'table';
        },
        opt,
      );
    }
    await step(
      'Trackers: the activated model with coefficients by named term',
      async () => {
        await page.goto(`${base}/#/trackers/${tracker}`);
        await page.getByTestId('coefficients').first().waitFor();
        const terms = await page.locator('[data-testid="coefficients"] tbody tr td:first-child').allTextContents();
        check(terms.includes('φ²θ'), `named terms expected, got ${terms.join(' ')}`);
        await plotted('plot-heatmap');
        await shot('trackers-model');
        const [download] = await Promise.all([page.waitForEvent('download'), page.getByTestId('download-model').first().click()]);
        const model = JSON.parse(fs.readFileSync(await download.path(), 'utf8'));
        check(model.systematic?.terms?.length === 10, 'the downloaded model JSON should have 10 named terms');
        // The Predict error panel now defaults to the active model and sends its id.
        const activeId = (await apiCall('GET', `/trackers/${tracker}`)).json?.active_model_id;
        check((await page.getByTestId('predict-model').inputValue()) === 'active', 'with an active model the panel should default to it');
        await page.locator('[data-testid="predict-tool"] option[value="standard-pointer"]').waitFor({ state: 'attached' });
        await page.getByTestId('predict-tool').selectOption('standard-pointer');
        const [resp] = await Promise.all([page.waitForResponse((r) => r.url().endsWith('/api/v1/predict') && r.request().method() === 'POST'), page.getByTestId('predict-submit').click()]);
        const sent = resp.request().postDataJSON();
        check(resp.status() === 200 && sent.model?.model_id === activeId, `predict with the active model #${activeId}: ${resp.status()}, sent ${JSON.stringify(sent.model)}`);
        await page.getByTestId('predict-clamped').waitFor();
        return `${terms.join(' ')}; downloaded ${download.suggestedFilename()}; predicted with the active model #${activeId} (${(await resp.json()).model})`;
      },
      opt,
    );
    await step(
      "Trackers: Correct a pose under the tracker's active model — at (−70, 0, 15)° P1…P6 clamped, at (−20, 10, 15)° none",
      async () => {
        const activeId = (await apiCall('GET', `/trackers/${tracker}`)).json?.active_model_id;
        check(activeId != null, 'needs the model fit_error_model activated');
        await page.goto(`${base}/#/trackers/${tracker}`);
        await page.getByTestId('correct-panel').waitFor();
        const six = ['P1', 'P2', 'P3', 'P4', 'P5', 'P6'];
        const tilted = await correctAt([-70, 0, 15]);
        check(tilted.status === 200, `POST /correct answered ${tilted.status}: ${JSON.stringify(tilted.body)}`);
        check(tilted.body.model_id === activeId && !('model_id' in tilted.sent), `corrected under the active model #${activeId}: ${tilted.body.model_id}`);
        check(JSON.stringify([...tilted.body.clamped_markers].sort()) === JSON.stringify(six), `all six IREDs should be clamped at (−70, 0, 15)°: ${JSON.stringify(tilted.body.clamped_markers)}`);
        const a = await correctShown(tilted.body, tilted.sent);
        check(a.warnings.length > 0, 'a clamp should come with a warning');
        await shot('trackers-correct-clamped');
        const inside = await correctAt([-20, 10, 15]);
        check(inside.status === 200, `POST /correct answered ${inside.status}: ${JSON.stringify(inside.body)}`);
        check(inside.body.clamped_markers.length === 0, `no marker should be clamped at (−20, 10, 15)°: ${JSON.stringify(inside.body.clamped_markers)}`);
        const b = await correctShown(inside.body, inside.sent);
        await shot('trackers-correct');
        return `model #${activeId}; (−70, 0, 15)°: ${a.ids.join(' ')} clamped, |ΔT| ${a.dT.toFixed(4)} mm, residual ${tilted.body.pose_residual_mm?.toFixed(4)} mm, ${tilted.body.iterations} iterations; (−20, 10, 15)°: none, |ΔT| ${b.dT.toFixed(4)} mm, converged ${inside.body.converged}`;
      },
      opt,
    );
    await step(
      "Results: a pivot with outlier rejection, and the tracker's active model predicting its error",
      async () => {
        // The mock calibrates pose sessions only, the server predicts from marker sessions.
        const session = mode === 'mock' ? sessionId : pointer;
        check(session, 'needs a session of the tracker');
        // The server: one rejection pass at 2σ, then the cap (clean data keep
        // peeling at a k this low under PLUS's rule, so the cap is what stops
        // it). The mock's simpler per-pose rule needs a lower k to drop any.
        const iterative = mode === 'mock' ? { k_sigma: 1.5, max_iterations: 20 } : { k_sigma: 2, max_iterations: 2 };
        const params = { session, method: 'iterative', iterative, predict_samples: 200, predict_seed: 1 };
        const id = await runJob('pivot_calibration', params);
        await waitResult(id);
        const result = (await apiCall('GET', `/jobs/${id}/result`)).json;
        check(result.outliers?.length > 0, `k = ${iterative.k_sigma} should leave poses out: ${JSON.stringify(result.outliers)}`);
        check(result.predicted_error?.monte_carlo?.samples === 200, `the Monte-Carlo was asked for: ${JSON.stringify(result.predicted_error)}`);
        check(result.predicted_error, `the tracker has an active model now: ${result.predicted_error_unavailable}`);
        const note = await checkPivotView(result);
        await shot('results-pivot-predicted');
        return note;
      },
      opt,
    );
    await step(
      'Jobs: cancel a running job',
      async () => {
        const id = await runJob('simulate_calibration', { tool: 'standard-pointer', models: [paper], n_poses: 100, repeats: 200000, seed: 3 });
        await page.goto(`${base}/#/jobs`);
        await page.getByTestId(`cancel-${id}`).click();
        const { status } = await waitJobRow(id, 30_000);
        check(status === 'cancelled', `expected cancelled, got ${status}`);
        return `job #${id} cancelled`;
      },
      opt,
    );
  }

  await step('no uncaught errors in the page', async () => {
    check(!pageErrors.length, pageErrors.join('\n'));
  });

  const failed = results.filter((r) => !r.ok);
  const warned = results.filter((r) => r.optional && r.ok);
  console.log(`\n${mode} server: ${results.length - failed.length - warned.length} passed, ${warned.length} optional failed, ${failed.length} failed. Screenshots in ${shots}/`);
  exitCode = failed.length ? 1 : 0;
} catch (e) {
  console.error(`e2e aborted: ${e.message}`);
  exitCode = 1;
} finally {
  await context?.close().catch(() => {});
  if (mock) mock.kill('SIGTERM');
  fs.rmSync(userDataDir, { recursive: true, force: true });
}
process.exit(exitCode);
