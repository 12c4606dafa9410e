// Drives etcnet's live page in headless Chromium (Debian's, through playwright-core) and prints
// what a person would see, as one JSON object, for tests/it/live.rs to check:
//   node page.mjs URL live SHOT.png   a run as it goes: waits for the run's end
//   node page.mjs URL file SHOT.png   a recording: plays, pauses and seeks
import { chromium } from "playwright-core";

const [, , url, mode, shot] = process.argv;
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
  ],
});
const out = { errors: [] };
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 1000 } });
  page.on("pageerror", (e) => out.errors.push(String(e)));
  page.on("console", (m) => m.type() === "error" && out.errors.push(m.text()));
  await page.goto(url);
  const table = (sel) => page.$$eval(`${sel} tbody tr`, (rows) => rows.map((r) => [...r.cells].map((c) => c.textContent)));
  // Pixels of the y series' colour (#1f77b4) on the y plot's canvas: the line was drawn.
  const drawn = () =>
    page.evaluate(() => {
      const c = document.querySelector("#plot-y canvas");
      const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
      let n = 0;
      for (let i = 0; i < d.length; i += 4) {
        if (Math.abs(d[i] - 31) + Math.abs(d[i + 1] - 119) + Math.abs(d[i + 2] - 180) < 60 && d[i + 3] > 200) n++;
      }
      return n;
    });
  // The page's state after two animation frames (everything queued is drawn).
  const settled = (f) => page.evaluate((f) => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => r(eval(f))))), f);
  const shown = () => settled("({k: window.etcnetStore().k, points: window.etcnetStore().y[0].length})");
  if (mode === "live") {
    // While the run goes: some steps drawn before its end.
    await page.waitForFunction(() => (window.etcnetStore?.().y[0].length ?? 0) > 20, null, { timeout: 120000 });
    out.during = { ...(await shown()), drawn: await drawn(), ended: await page.evaluate(() => !!window.etcnetStore().metrics?.final) };
    await page.waitForSelector("#links tbody tr", { timeout: 120000 });
    out.end = await shown();
    out.drawn = await drawn();
    out.links = await table("#links");
    out.live = await table("#live-links");
    out.savings = await page.textContent("#savings");
    out.banners = await page.$$eval("#banners .banner", (b) => b.map((x) => x.textContent));
  } else {
    await page.waitForSelector("#player.on");
    const max = Number(await page.getAttribute("#seek", "max"));
    out.max = max;
    out.start = await shown();
    await page.click("#play");
    await page.waitForFunction(() => window.etcnetStore().k > 10, null, { timeout: 60000 });
    await page.click("#play");
    out.paused = await shown();
    out.pausedLater = await shown();
    out.button = await page.textContent("#play");
    const seek = async (v) => {
      await page.$eval("#seek", (el, v) => ((el.value = v), el.dispatchEvent(new Event("input"))), v);
      return { ...(await shown()), live: await table("#live-links") };
    };
    out.middle = await seek(Math.floor(max / 2));
    out.back = await seek(5);
    out.last = await seek(max);
    out.drawn = await drawn();
  }
  await page.screenshot({ path: shot, fullPage: true });
} finally {
  await browser.close();
}
console.log(JSON.stringify(out));
