// Drives the operator dashboard in headless Chromium (Debian's
// /usr/bin/chromium, or $CHROMIUM), as an operator would: waits for the
// page to connect and the state to flow; holds ArrowUp for 3 s and checks
// the robot drove forward, then lets go and checks it stops; holds it
// again, presses Space and checks the e-stop latched and the robot stopped
// (with ArrowUp still held), resets it with R and checks it is ready; holds
// a key on a second page and closes that page, and checks the robot stops;
// turns with a (fake) gamepad on a third page and checks that the pad
// stops driving once its page loses the focus or is hidden; and presses
// Space with the page's link cut and checks it says "E-STOP NOT SENT".
// Saves screenshots. Run by tests/tests/dashboard_browser.rs against the
// demo with `--input web`.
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

/** Standing still: the commanded speed and turn rate this small count as zero. */
const STILL = 0.02;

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
  const context = await browser.newContext({ viewport: { width: 1280, height: 800 }, deviceScaleFactor: 1 });
  const problems = [];
  const watch = (p, name) => {
    p.on('pageerror', (e) => problems.push(`${name}: page error: ${e.message}`));
    p.on('console', (m) => {
      if (m.type() === 'error') problems.push(`${name}: console error: ${m.text()}`);
    });
    p.on('requestfailed', (r) => problems.push(`${name}: request failed: ${r.url()}`));
  };
  const page = await context.newPage();
  watch(page, 'page');
  await page.goto(url);

  const hooksOf = (p) =>
    p.evaluate(() => {
      const d = document.body.dataset;
      const num = (v) => (v === undefined || v === '' ? null : Number(v));
      return {
        connected: d.connected === 'true',
        status: d.status,
        updates: Number(d.updates || 0),
        x: num(d.poseX),
        y: num(d.poseY),
        heading: num(d.heading),
        speed: num(d.speed),
        turn: num(d.turn),
        source: d.source,
        estopNotSent: d.estopNotSent === 'true',
        banner: document.getElementById('banner-word').textContent,
      };
    });
  const hooks = () => hooksOf(page);
  const waitFor = async (what, test, timeoutMs, p = page) => {
    const until = Date.now() + timeoutMs;
    let h = await hooksOf(p);
    while (!test(h)) {
      if (Date.now() > until) fail(`${what}: not within ${timeoutMs / 1000} s (page: ${JSON.stringify(h)})`);
      await sleep(100);
      h = await hooksOf(p);
    }
    return h;
  };
  const still = (h) => h.speed !== null && h.speed < STILL && h.turn !== null && h.turn < STILL;
  const ready = (h) => h.status === 'deadman_released' || h.status === 'driving';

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

  // Letting go stops it.
  await page.keyboard.up('ArrowUp');
  await waitFor('the robot stops when ArrowUp is released', (h) => still(h) && h.status === 'deadman_released', 2000);
  console.log('released: robot stopped');

  // E-stop with the stick held: the robot stops and stays stopped.
  await page.keyboard.down('ArrowUp');
  await waitFor('ArrowUp held again drives', (h) => h.status === 'driving', 3000);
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

  // Reset: the robot is ready to drive again (not merely "not e-stopped":
  // offline or ended would be that too).
  await page.keyboard.press('KeyR');
  await waitFor('the e-stop resets to ready', ready, 3000);
  console.log('reset: ready');

  // A second page holds ArrowDown and drives; closed while held, it stops.
  const second = await context.newPage();
  watch(second, 'second page');
  await second.goto(url);
  await waitFor('the second page connects', (h) => h.connected && h.x !== null, 15000, second);
  await second.keyboard.down('ArrowDown');
  await waitFor('the second page drives', (h) => h.status === 'driving' && h.speed > 0.05, 3000);
  await second.close();
  await waitFor('the robot stops when the page holding the key closes', (h) => still(h) && ready(h), 2000);
  console.log('second page closed while held: robot stopped');

  // A gamepad (a fake one: headless has none) drives only while its page
  // is in front: A held, left stick left, a turn on the spot.
  const third = await context.newPage();
  watch(third, 'gamepad page');
  await third.addInitScript(() => {
    const pad = {
      id: 'fake pad',
      index: 0,
      connected: true,
      mapping: 'standard',
      timestamp: 0,
      axes: [-0.6, 0, 0, 0],
      buttons: Array.from({ length: 16 }, (_, i) => ({ pressed: i === 0, touched: i === 0, value: i === 0 ? 1 : 0 })),
      vibrationActuator: null,
    };
    navigator.getGamepads = () => [pad];
    window.__away = { focus: false, hidden: false };
    const hasFocus = Document.prototype.hasFocus;
    Document.prototype.hasFocus = function () {
      return !window.__away.focus && hasFocus.call(this);
    };
    Object.defineProperty(Document.prototype, 'visibilityState', {
      configurable: true,
      get: () => (window.__away.hidden ? 'hidden' : 'visible'),
    });
  });
  await third.goto(url);
  await third.bringToFront();
  await waitFor('the gamepad page connects', (h) => h.connected && h.x !== null, 15000, third);
  const turning = (h) => h.status === 'driving' && h.source === 'browser' && h.turn > 0.1;
  await waitFor('the gamepad turns the robot', turning, 3000);
  await third.evaluate(() => { window.__away.focus = true; });
  await waitFor('the robot stops when the gamepad page loses the focus', (h) => still(h) && ready(h), 2000);
  await third.evaluate(() => { window.__away.focus = false; });
  await waitFor('the gamepad turns the robot again', turning, 3000);
  await third.evaluate(() => { window.__away.hidden = true; });
  await waitFor('the robot stops when the gamepad page is hidden', (h) => still(h) && ready(h), 2000);
  await third.close();
  console.log('gamepad: drives in front, not when unfocused or hidden');

  // An e-stop that cannot be sent says so, biggest.
  await page.bringToFront();
  await page.evaluate(() => S.ws.close());
  await page.keyboard.press('Space');
  const unsent = await waitFor('E-STOP NOT SENT shows', (h) => h.estopNotSent, 1000);
  if (unsent.banner !== 'E-STOP NOT SENT') fail(`the banner says ${unsent.banner}, not E-STOP NOT SENT`);
  console.log('an e-stop with no link: E-STOP NOT SENT');

  if (problems.length) fail(problems.join('; '));
  console.log(`screenshots: ${shot}, ${drivingShot}`);
} catch (e) {
  console.error(`dashboard test failed: ${e.message}`);
  code = 1;
} finally {
  await browser.close();
}
process.exit(code);
