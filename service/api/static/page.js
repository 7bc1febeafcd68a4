// The page: sends a frame to POST /v1/perceive and draws the answer (see service/api/routers/page.py).
"use strict";

const $ = (id) => document.getElementById(id);
const GOLDEN = 0.6180339887;
const UNCLASSIFIED = [128, 128, 128];
const ALPHA = 0.45;
let fullParts = [];  // the served model's full-part labels: they fix each label's colour
let samples = [];

// The colour of a full-part label, the same as service/visualize.py's label_colour (OpenCV HSV, hue 0-180).
function labelColour(label) {
  if (!label) return UNCLASSIFIED;
  let index = fullParts.indexOf(label);
  if (index < 0) index = [...label].reduce((s, ch) => s + ch.charCodeAt(0), 0) % Math.max(fullParts.length, 1);
  const hue = (Math.floor(index * GOLDEN * 180) % 180) * 2;
  const s = 210 / 255, v = (index % 2 === 0 ? 255 : 200) / 255;
  const f = (n) => {
    const k = (n + hue / 60) % 6;
    return Math.round(255 * (v - v * s * Math.max(0, Math.min(k, 4 - k, 1))));
  };
  return [f(5), f(3), f(1)];
}
const css = ([r, g, b]) => `rgb(${r}, ${g}, ${b})`;

function setStatus(text) { $("status").textContent = text; }

function showError(text) {
  $("error").textContent = text;
  $("error").hidden = false;
}

async function loadModel() {
  try {
    const response = await fetch("/v1/model");
    if (response.status === 503) {
      $("model-info").textContent = "model: still loading...";
      setTimeout(loadModel, 1000);
      return;
    }
    const model = await response.json();
    fullParts = model.labels?.full_parts ?? [];
    $("model-info").textContent = `model: ${model.name} ${model.version}, inputs ${model.channels.join(", ")}`;
  } catch (exc) {
    $("model-info").textContent = `model: not reachable (${exc.message})`;
  }
}

async function loadSamples() {
  samples = await (await fetch("/samples.json")).json();
  $("sample").replaceChildren(...samples.map((s) => new Option(s.name, s.name)));
  $("sample").dispatchEvent(new Event("change"));
}

async function sampleOptions() {
  const sample = samples.find((s) => s.name === $("sample").value);
  if (sample) $("options").value = await (await fetch(sample.options)).text();
}

async function fetchBlob(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return response.blob();
}

// Send one frame: {rgb, depth, segments?} blobs and the options text; draw the answer or its error.
async function perceive(files, truth) {
  $("error").hidden = true;
  const body = new FormData();
  for (const name of ["rgb", "depth", "segments"]) if (files[name]) body.append(name, files[name], name + ".png");
  const options = $("options").value.trim();
  if (options) body.append("options", options);
  setStatus("perceiving...");
  const t0 = performance.now();
  let response, answer;
  try {
    response = await fetch("/v1/perceive", {method: "POST", body});
    answer = await response.json();
  } catch (exc) {
    setStatus("");
    showError(`no answer from the service: ${exc.message}`);
    return;
  }
  if (!response.ok) {
    setStatus("");
    const error = answer.error ?? {message: JSON.stringify(answer)};
    showError(`HTTP ${response.status}${error.field ? ` · ${error.field}` : ""}: ${error.message}`);
    return;
  }
  setStatus(`answered in ${(performance.now() - t0).toFixed(0)} ms`);
  try {
    await render(files, answer, truth);
  } catch (exc) {
    showError(`the answer arrived but could not be drawn: ${exc.message}`);
  }
}

// Segment ids (H*W) of the answer's own segmentation, else of the uploaded segments.
async function segmentIds(files, answer) {
  const seg = answer.segmentation;
  if (seg && seg.data) {
    const bytes = Uint8Array.from(atob(seg.data), (c) => c.charCodeAt(0));
    return decodePng(bytes.buffer);
  }
  return files.segments ? decodePng(await files.segments.arrayBuffer()) : null;
}

// The object's box [u0, v0, u1, v1] in pixels (u1, v1 exclusive): object.bbox when the answer has one
// ([u0, v0, u1, v1] or {x, y, width, height}), else the extent of its segments' pixels.
function objectBox(object, ids) {
  const b = object.bbox;
  if (Array.isArray(b) && b.length === 4) return b;
  if (b && typeof b === "object" && "width" in b) return [b.x, b.y, b.x + b.width, b.y + b.height];
  if (!ids) return null;
  const wanted = new Set(object.segment_ids);
  let u0 = Infinity, v0 = Infinity, u1 = -1, v1 = -1;
  for (let k = 0; k < ids.values.length; k++) {
    if (!wanted.has(ids.values[k])) continue;
    const u = k % ids.width, v = (k - u) / ids.width;
    if (u < u0) u0 = u;
    if (u > u1) u1 = u;
    if (v < v0) v0 = v;
    if (v > v1) v1 = v;
  }
  return u1 < 0 ? null : [u0, v0, u1 + 1, v1 + 1];
}

function drawFloorArrow(ctx, box, degrees, scale) {
  const [u0, , u1, v1] = box;
  const cu = (u0 + u1) / 2, cv = v1 - 4 * scale, r = Math.max(18 * scale, (u1 - u0) * 0.35);
  const a = (degrees * Math.PI) / 180;
  const du = Math.cos(a) * r, dv = -Math.sin(a) * r * 0.35;  // the floor seen obliquely: depth flattened
  ctx.save();
  ctx.lineWidth = 2 * scale;
  ctx.strokeStyle = "rgba(255, 255, 255, 0.8)";
  ctx.beginPath();
  ctx.ellipse(cu, cv, r, r * 0.35, 0, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.strokeStyle = ctx.fillStyle = "#ffd400";
  ctx.lineWidth = 3 * scale;
  ctx.beginPath();
  ctx.moveTo(cu, cv);
  ctx.lineTo(cu + du, cv + dv);
  ctx.stroke();
  const head = Math.atan2(dv, du), h = 9 * scale;
  ctx.beginPath();
  ctx.moveTo(cu + du, cv + dv);
  ctx.lineTo(cu + du - h * Math.cos(head - 0.45), cv + dv - h * Math.sin(head - 0.45));
  ctx.lineTo(cu + du - h * Math.cos(head + 0.45), cv + dv - h * Math.sin(head + 0.45));
  ctx.fill();
  ctx.restore();
}

async function render(files, answer, truth) {
  const image = await createImageBitmap(files.rgb);
  const ids = await segmentIds(files, answer);
  const canvas = $("frame");
  canvas.width = image.width;
  canvas.height = image.height;
  const ctx = canvas.getContext("2d");
  ctx.drawImage(image, 0, 0);
  const parts = new Map();
  for (const object of answer.objects) for (const part of object.parts) parts.set(part.segment_id, part);

  if (ids && ids.width === image.width && ids.height === image.height) {
    const pixels = ctx.getImageData(0, 0, image.width, image.height);
    const colours = new Map([...parts].map(([id, part]) => [id, labelColour(part.label)]));
    for (let k = 0; k < ids.values.length; k++) {
      const colour = colours.get(ids.values[k]);
      if (!colour) continue;
      for (let c = 0; c < 3; c++) pixels.data[4 * k + c] = (1 - ALPHA) * pixels.data[4 * k + c] + ALPHA * colour[c];
    }
    ctx.putImageData(pixels, 0, 0);
  } else if (ids) {
    showError(`segments are ${ids.width}x${ids.height}, the rgb ${image.width}x${image.height}: parts not coloured`);
  }

  const scale = Math.max(1, image.width / 640);
  ctx.font = `${14 * scale}px sans-serif`;
  const boxes = answer.objects.map((object) => objectBox(object, ids));
  answer.objects.forEach((object, i) => {
    const box = boxes[i];
    if (!box) return;
    ctx.lineWidth = 2 * scale;
    ctx.strokeStyle = "#ffffff";
    ctx.strokeRect(box[0], box[1], box[2] - box[0], box[3] - box[1]);
    const text = object.object_class
      ? `${i + 1}: ${object.object_class.label} ${object.object_class.probability.toFixed(2)}`
      : `${i + 1}: unclassified`;
    const width = ctx.measureText(text).width + 8 * scale;
    ctx.fillStyle = "rgba(0, 0, 0, 0.7)";
    ctx.fillRect(box[0], Math.max(0, box[1] - 20 * scale), width, 20 * scale);
    ctx.fillStyle = "#ffffff";
    ctx.fillText(text, box[0] + 4 * scale, Math.max(15 * scale, box[1] - 5 * scale));
    if (object.rotation) drawFloorArrow(ctx, box, object.rotation.degrees, scale);
  });

  renderLegend(parts);
  renderObjects(answer, boxes, truth);
  renderTimings(answer.timings_ms ?? {});
  $("raw-json").textContent = JSON.stringify(answer, null, 2);
  $("result").hidden = false;
}

function renderLegend(parts) {
  const counts = new Map();
  for (const part of parts.values()) {
    const key = part.label ?? `unclassified: ${part.status}`;
    counts.set(key, (counts.get(key) ?? 0) + 1);
  }
  $("legend").replaceChildren(...[...counts].sort().map(([key, n]) => {
    const item = document.createElement("li");
    const swatch = document.createElement("span");
    swatch.className = "swatch";
    swatch.style.background = css(labelColour(key.startsWith("unclassified") ? null : key));
    const name = document.createElement("span");
    name.className = "part-label";
    name.textContent = key;
    item.append(swatch, name, ` ×${n}`);
    return item;
  }));
}

// A compass rose seen from above: 0° = image right, 90° = away from the camera, counter-clockwise.
function compass(degrees) {
  const ns = "http://www.w3.org/2000/svg";
  const svg = document.createElementNS(ns, "svg");
  svg.setAttribute("viewBox", "-78 -62 156 126");
  svg.setAttribute("class", "compass");
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", `rotation ${degrees.toFixed(0)} degrees`);
  const a = (degrees * Math.PI) / 180, x = 38 * Math.cos(a), y = -38 * Math.sin(a);
  svg.innerHTML = `
    <circle r="40" class="rose"/>
    ${[0, 90, 180, 270].map((d) => {
      const t = (d * Math.PI) / 180;
      return `<line x1="${36 * Math.cos(t)}" y1="${-36 * Math.sin(t)}" x2="${44 * Math.cos(t)}" y2="${-44 * Math.sin(t)}" class="tick"/>
        <text x="${53 * Math.cos(t)}" y="${-53 * Math.sin(t) + 4}" class="tick-label">${d === 270 ? "270° camera" : `${d}°`}</text>`;
    }).join("")}
    <line x1="0" y1="0" x2="${x}" y2="${y}" class="needle"/>
    <circle cx="${x}" cy="${y}" r="5" class="needle-tip"/>`;
  return svg;
}

function mark(ok) {
  const span = document.createElement("span");
  span.className = ok ? "right" : "wrong";
  span.textContent = ok ? "✓" : "✗";
  span.title = ok ? "matches the frame's truth" : "differs from the frame's truth";
  return span;
}

function renderObjects(answer, boxes, truth) {
  $("objects").replaceChildren(...answer.objects.map((object, i) => {
    const card = document.createElement("article");
    card.className = "object";
    const title = document.createElement("h3");
    const cls = object.object_class;
    title.append(`${i + 1}. `);
    const label = document.createElement("span");
    label.className = "object-label";
    label.textContent = cls ? cls.label : "unclassified";
    title.append(label, cls ? ` ${(100 * cls.probability).toFixed(1)}%` : "");
    if (truth && cls) title.append(" ", mark(cls.label === truth.class));
    const facts = document.createElement("p");
    const box = boxes[i];
    facts.textContent = [
      box ? `box u ${box[0]}-${box[2]}, v ${box[1]}-${box[3]} px` : "no box",
      object.rotation ? `rotation ${object.rotation.degrees.toFixed(1)}°` : "no rotation",
      truth?.class ? `truth: ${truth.class}` : "",
    ].filter(Boolean).join(" · ");
    const table = document.createElement("table");
    table.className = "parts";
    table.innerHTML = "<tr><th>segment</th><th>part</th><th>p</th><th>pixels</th></tr>";
    for (const part of object.parts) {
      const row = table.insertRow();
      row.insertCell().textContent = part.segment_id;
      const name = row.insertCell();
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      swatch.style.background = css(labelColour(part.label));
      name.append(swatch, part.label ?? `${part.status}: ${part.reason}`);
      const expected = truth?.parts?.[String(part.segment_id)];
      if (expected && part.label) name.append(" ", mark(part.label === expected));
      row.insertCell().textContent = part.probability == null ? "" : part.probability.toFixed(2);
      row.insertCell().textContent = part.pixels;
    }
    const body = document.createElement("div");
    body.className = "object-body";
    const text = document.createElement("div");
    text.append(facts, table);
    body.append(text);
    if (object.rotation) body.append(compass(object.rotation.degrees));
    card.append(title, body);
    return card;
  }));
}

function renderTimings(timings) {
  const entries = Object.entries(timings);
  const longest = Math.max(1e-9, ...entries.filter(([k]) => k !== "total").map(([, v]) => v));
  $("timings").replaceChildren(...entries.map(([stage, ms]) => {
    const row = document.createElement("tr");
    const bar = stage === "total" ? "" : `<span class="bar" style="width:${(100 * ms) / longest}%"></span>`;
    row.innerHTML = `<th>${stage}</th><td>${ms.toFixed(1)} ms</td><td class="bar-cell">${bar}</td>`;
    return row;
  }));
}

$("sample").addEventListener("change", sampleOptions);

$("sample-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const sample = samples.find((s) => s.name === $("sample").value);
  if (!sample) return;
  try {
    const [rgb, depth, segments] = await Promise.all([sample.rgb, sample.depth, sample.segments].map(fetchBlob));
    const truth = sample.truth ? await (await fetch(sample.truth)).json() : null;
    await perceive({rgb, depth, segments}, truth);
  } catch (exc) {
    showError(exc.message);
  }
});

$("upload-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const files = {rgb: $("rgb").files[0], depth: $("depth").files[0], segments: $("segments").files[0]};
  await perceive(files, null);
});

loadModel();
loadSamples();
