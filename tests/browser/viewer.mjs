// Drives the focusreg viewer (/ui) in headless Chromium the way a user would: upload a CAD model
// through the page, pick a ready model, choose a scene file, click Register, check the instance
// list and the pose of a clicked instance, and save screenshots. Prints one JSON line with what
// the page showed; exits non-zero (with the reason on stderr) when anything is missing.
//
//   node viewer.mjs --url http://127.0.0.1:8080 --model nut --scene scene.ply \
//        [--upload-file nut.stl --upload-id nut-ui] [--api-key KEY] --canvas-png view.png [--page-png page.png]
//
// With --api-key the server is expected to have access control on: the page must first ask for
// a key (on the 401 of its first call), then work with the key entered.
//
// Used by tests/viewer_browser.rs and to take the README screenshot.

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { chromium } from 'playwright-core';

function parseArgs(argv) {
  const out = {};
  for (let i = 0; i < argv.length; i += 2) {
    if (!argv[i].startsWith('--') || argv[i + 1] === undefined) throw new Error(`bad argument ${argv[i]}`);
    out[argv[i].slice(2)] = argv[i + 1];
  }
  for (const need of ['url', 'model', 'scene', 'canvas-png']) {
    if (!out[need]) throw new Error(`--${need} is required`);
  }
  return out;
}

const args = parseArgs(process.argv.slice(2));
const timeout = Number(args['timeout-ms'] ?? 240000);
const executablePath = args.chromium ?? '/usr/bin/chromium';
if (!fs.existsSync(executablePath)) {
  console.error(`no Chromium at ${executablePath}: run ./scripts/setup.sh (Debian packages chromium, chromium-driver)`);
  process.exit(2);
}
const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'focusreg-chromium-'));
const errors = [];
let context;

// Clicks Register once more and waits for the page's `n`-th registration (or its error).
async function registerAgain(page, n, what) {
  await page.click('#register');
  await page.waitForFunction(
    (k) => window.__viewer.registrations >= k || document.getElementById('status').classList.contains('error'),
    n,
    { timeout },
  );
  if (await page.$('#status.error')) fail(`${what} failed: ${await page.textContent('#status')}`);
}

function fail(msg) {
  throw new Error(`${msg}${errors.length ? `\npage errors:\n${errors.join('\n')}` : ''}`);
}

try {
  context = await chromium.launchPersistentContext(userDataDir, {
    executablePath,
    headless: true,
    viewport: { width: Number(args.width ?? 1280), height: Number(args.height ?? 760) },
    args: [
      '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
      // WebGL without a GPU: SwiftShader through ANGLE.
      '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
      // Containers often have a 64 MB /dev/shm, too small for the renderer's shared memory.
      '--disable-dev-shm-usage',
    ],
    timeout: 60000,
  });
  const page = context.pages()[0] ?? (await context.newPage());
  page.setDefaultTimeout(timeout);
  page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
  page.on('console', (m) => { if (m.type() === 'error') errors.push(`console: ${m.text()}`); });
  page.on('response', (r) => { if (r.status() >= 400) errors.push(`HTTP ${r.status()}: ${r.request().method()} ${r.url()}`); });
  page.on('requestfailed', (r) => errors.push(`request failed: ${r.url()} ${r.failure()?.errorText}`));

  await page.goto(`${args.url}/ui`);
  const row = (id, status) => `#models tbody tr[data-id="${id}"]${status ? `[data-status="${status}"]` : ''}`;
  let askedForKey = false;
  if (args['api-key']) {
    // The page's first call is refused; it shows the key field and says why.
    await page.waitForSelector('#key-section:not([hidden])');
    const why = await page.textContent('#status');
    if (!/API key/.test(why)) fail(`the page did not ask for a key: ${why}`);
    askedForKey = true;
    // The refusals up to here were expected.
    errors.length = 0;
    await page.fill('#api-key', args['api-key']);
    await page.click('#use-key');
  }
  await page.waitForSelector(row(args.model, 'ready'));

  // A CAD upload through the page's form, prepared by the server, listed as ready.
  if (args['upload-file']) {
    await page.fill('#model-id', args['upload-id']);
    await page.setInputFiles('#model-file', args['upload-file']);
    await page.click('#upload');
    await page.waitForSelector(`${row(args['upload-id'])}:is([data-status="ready"],[data-status="failed"])`);
    const st = await page.getAttribute(row(args['upload-id']), 'data-status');
    if (st !== 'ready') fail(`uploaded model ${args['upload-id']} is ${st}`);
  }

  // Registration of the scene file against the chosen model, by clicking.
  await page.click(row(args.model));
  await page.setInputFiles('#scene-file', args.scene);
  await page.click('#register');
  await page.waitForFunction(
    () => window.__viewer.drawn || document.getElementById('status').classList.contains('error'),
    null,
    { timeout },
  );
  const status = await page.textContent('#status');
  if (await page.$('#status.error')) fail(`the page reports an error: ${status}`);

  const instances = await page.$$eval('#instances li', (lis) =>
    lis.map((li) => ({ confidence: Number(li.dataset.confidence), text: li.textContent })));
  if (instances.length < 1) fail(`no instances listed (status: ${status})`);
  for (const i of instances) {
    if (!(i.confidence >= 0 && i.confidence <= 1)) fail(`bad confidence in ${JSON.stringify(i)}`);
  }
  const timing = Object.fromEntries(await page.$$eval('#timing tr', (trs) =>
    trs.map((tr) => [tr.dataset.stage, Number(tr.cells[1].textContent)])));

  // Clicking an instance shows its pose.
  const pick = Math.min(instances.length - 1, Number(args.pick ?? 0));
  await page.click(`#instances li[data-index="${pick}"]`);
  await page.waitForSelector('#pose:not([hidden])');
  const pose = (await page.textContent('#pose-matrix')).trim().split(/\s+/).map(Number);
  if (pose.length !== 16 || pose.some((v) => !Number.isFinite(v))) fail(`pose shown is not 4x4: ${pose}`);
  const poseExtra = await page.textContent('#pose-extra');

  await page.waitForFunction(() => window.__viewer.frames > 0);
  const webgl = await page.evaluate(() => window.__viewer.webgl);
  await page.locator('#view canvas').screenshot({ path: args['canvas-png'] });
  if (args['page-png']) await page.screenshot({ path: args['page-png'] });

  // The cell options: a camera pose (here the identity, so the same scene in the base frame),
  // the order by height; the answer says which frame its poses are in.
  const identity = '1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1';
  await page.fill('#camera-pose', identity);
  await page.selectOption('#sort', 'height');
  await registerAgain(page, 2, 'the base-frame registration');
  const frame = await page.evaluate(() => window.__viewer.frame);
  const baseInstances = await page.$$eval('#instances li', (lis) => lis.length);
  // A named camera (stored by the test: the identity pose) instead of the pose, in its units.
  await page.fill('#camera-pose', '');
  await page.fill('#camera', 'cell-ui');
  await page.selectOption('#scene-units', '');
  await registerAgain(page, 3, 'the named-camera registration');
  const cameraFrame = await page.evaluate(() => window.__viewer.frame);
  const cameraUnits = await page.evaluate(() => window.__viewer.units);
  const cameraInstances = await page.$$eval('#instances li', (lis) => lis.length);
  const keyInStorage = await page.evaluate(() => sessionStorage.getItem('focusreg-api-key') !== null);
  console.log(JSON.stringify({ status, instances, timing, pick, pose, poseExtra, webgl, errors, askedForKey, keyInStorage, frame, baseInstances, cameraFrame, cameraUnits, cameraInstances }));
} catch (e) {
  console.error(`viewer test failed: ${e.stack ?? e}${errors.length ? `\n${errors.join('\n')}` : ''}`);
  process.exitCode = 1;
} finally {
  if (context) await context.close();
  fs.rmSync(userDataDir, { recursive: true, force: true });
}
