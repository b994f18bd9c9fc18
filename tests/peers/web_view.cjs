// Drives a real headless Chromium (Debian's) through the pilot's page of `oislam replay --http`:
// collects console errors, reads the status table and the drawn track twice during the run and
// once at its end, and takes a screenshot. Prints one JSON object.
//
//   node tests/peers/web_view.cjs URL SCREENSHOT.png WEB_DIR
"use strict";
const path = require("path");
const [url, screenshot, webDir] = process.argv.slice(2);
const { chromium } = require(path.join(path.resolve(webDir), "node_modules", "playwright-core"));

// What the page shows: the status table as name -> value, and the drawn track's length.
const read = (page) =>
  page.evaluate(() => {
    const status = {};
    for (const tr of document.querySelectorAll("#status tr")) {
      status[tr.cells[0].textContent] = tr.cells[1].textContent;
    }
    const clock = document.getElementById("clock").textContent;
    const track = document.querySelector("path.track");
    const tiles = document.querySelectorAll("img.leaflet-tile-loaded").length;
    return { clock, status, track: track ? track.getAttribute("d") || "" : "", tiles };
  });

(async () => {
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
      "--disable-component-update", "--disable-sync"],
  });
  const errors = [];
  const page = await browser.newPage({ viewport: { width: 1280, height: 800 } });
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(url);
  await page.waitForSelector("#status tr", { timeout: 30000 });
  const first = await read(page);
  await page.waitForTimeout(3000);
  const second = await read(page);
  // The end of the run: the clock stands still for two seconds.
  let last = second;
  for (let i = 0; i < 60; i++) {
    await page.waitForTimeout(2000);
    const now = await read(page);
    if (now.clock === last.clock) { last = now; break; }
    last = now;
  }
  await page.screenshot({ path: screenshot });
  // A reload shows the same: the page holds no state of its own.
  await page.reload();
  await page.waitForSelector("#status tr", { timeout: 30000 });
  await page.waitForTimeout(1000);
  const reloaded = await read(page);
  await browser.close();
  console.log(JSON.stringify({ errors, first, second, last, reloaded }));
})().catch((e) => { console.error(e); process.exit(1); });
