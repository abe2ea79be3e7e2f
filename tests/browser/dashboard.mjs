// Drives the operator dashboard in headless Chromium (Debian's
// /usr/bin/chromium, or $CHROMIUM), as an operator would: waits for the
// page to connect and the state to flow, holds ArrowUp for 3 s and checks
// the robot drove forward, presses Space and checks the e-stop latched and
// the robot stopped (with ArrowUp still held), resets it with R, and saves
// screenshots. Run by tests/tests/dashboard_browser.rs against
// `operator-station demo --input web`.
//
//   node dashboard.mjs URL SCREENSHOT.png
//
// Also writes SCREENSHOT-driving.png, taken while driving. Exits non-zero
// with a message on any failure.
import { chromium } from 'playwright-core';

const [url, shot] = process.argv.slice(2);
if (!url || !shot) {
  console.error('usage: node dashboard.mjs URL SCREENSHOT.png');
  process.exit(2);
}
const drivingShot = shot.replace(/\.png$/, '') + '-driving.png';
const executablePath = process.env.CHROMIUM || '/usr/bin/chromium';

function fail(why) {
  throw new Error(why);
}

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

const browser = await chromium.launch({
  executablePath,
  // As root in a container: no sandbox; and nothing that calls home.
  args: [
    '--headless',
    '--no-sandbox',
    '--disable-gpu',
    '--disable-quic',
    '--no-first-run',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
  ],
});
let code = 0;
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 800 }, deviceScaleFactor: 1 });
  const problems = [];
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  page.on('console', (m) => {
    if (m.type() === 'error') problems.push(`console error: ${m.text()}`);
  });
  page.on('requestfailed', (r) => problems.push(`request failed: ${r.url()}`));
  await page.goto(url);

  const hooks = () =>
    page.evaluate(() => {
      const d = document.body.dataset;
      return {
        connected: d.connected === 'true',
        status: d.status,
        updates: Number(d.updates || 0),
        x: d.poseX === undefined ? null : Number(d.poseX),
        y: d.poseY === undefined ? null : Number(d.poseY),
        heading: d.heading === undefined ? null : Number(d.heading),
        speed: d.speed === undefined || d.speed === '' ? null : Number(d.speed),
        source: d.source,
      };
    });
  const waitFor = async (what, test, timeoutMs) => {
    const until = Date.now() + timeoutMs;
    let h = await hooks();
    while (!test(h)) {
      if (Date.now() > until) fail(`${what}: not within ${timeoutMs / 1000} s (page: ${JSON.stringify(h)})`);
      await sleep(100);
      h = await hooks();
    }
    return h;
  };

  // Connected, and the state flows with a pose in it.
  await waitFor('the page connects', (h) => h.connected, 15000);
  const first = await waitFor('a pose arrives', (h) => h.x !== null && h.status !== 'connecting', 20000);
  await sleep(1000);
  const later = await hooks();
  const rate = later.updates - first.updates;
  if (rate < 10) fail(`only ${rate} state updates in a second (the server sends 25 Hz)`);
  console.log(`connected: ${rate} state updates/s, status ${later.status}, pose ${later.x}, ${later.y}`);

  // Drive forward for 3 s with ArrowUp held.
  const start = await hooks();
  await page.keyboard.down('ArrowUp');
  await sleep(1500);
  const driving = await hooks();
  if (driving.status !== 'driving') fail(`status is ${driving.status} with ArrowUp held, not driving`);
  if (driving.source !== 'browser') fail(`the stick came from ${driving.source}, not the browser`);
  // Near the pillar ahead of the start by now: forces on the screen.
  await sleep(1000);
  await page.screenshot({ path: drivingShot });
  await sleep(500);
  const moved = await hooks();
  const forward = (moved.x - start.x) * Math.cos(start.heading) + (moved.y - start.y) * Math.sin(start.heading);
  if (!(forward > 0.3)) fail(`the robot went ${forward.toFixed(3)} m forward in 3 s with ArrowUp held (want > 0.3)`);
  console.log(`drove ${forward.toFixed(2)} m forward`);

  // E-stop with the stick still held: the robot stops and stays stopped.
  await page.keyboard.press('Space');
  await waitFor('the e-stop shows', (h) => h.status === 'e_stop', 2000);
  await waitFor('the robot stops', (h) => h.speed !== null && h.speed < 0.01, 2500);
  const stopped = await hooks();
  await sleep(1000);
  const after = await hooks();
  const crept = Math.hypot(after.x - stopped.x, after.y - stopped.y);
  if (crept > 0.01) fail(`the robot moved ${crept.toFixed(3)} m during a second of e-stop`);
  if (after.status !== 'e_stop') fail(`the e-stop did not latch: status ${after.status}`);
  console.log('e-stop latched, robot still');
  await page.keyboard.up('ArrowUp');
  await page.screenshot({ path: shot });

  // Reset: the e-stop clears.
  await page.keyboard.press('KeyR');
  await waitFor('the e-stop resets', (h) => h.status !== 'e_stop', 3000);

  if (problems.length) fail(problems.join('; '));
  console.log(`screenshots: ${shot}, ${drivingShot}`);
} catch (e) {
  console.error(`dashboard test failed: ${e.message}`);
  code = 1;
} finally {
  await browser.close();
}
process.exit(code);
