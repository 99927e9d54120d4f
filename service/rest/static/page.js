// The pose page: photos in, POST v1/poses, ranked hypotheses per photo and the cameras in 3D (plain canvas).
// Poses are OpenCV world-to-camera in the first photo's frame (X_cam = R X + t, y down); the object sits at
// the origin, the first camera at (0, 0, -1).
"use strict";

const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
  "#bcbd22", "#17becf"];
const FORMATS = ["image/jpeg", "image/png", "image/webp"];
const MIN_IMAGES = 2, MAX_IMAGES = 10;
const state = { files: [], urls: [], sizes: [], answer: null, yaw: -0.7, pitch: 0.45, zoom: 1 };
const $ = (id) => document.getElementById(id);

function setStatus(text, isError) {
  const status = $("status");
  status.textContent = text;
  status.classList.toggle("error", Boolean(isError));
}

function setFiles(list) {
  const all = Array.from(list);
  const images = all.filter((file) => FORMATS.includes(file.type) || /\.(jpe?g|png|webp)$/i.test(file.name));
  state.urls.forEach((url) => URL.revokeObjectURL(url));
  state.files = images;
  state.urls = images.map((file) => URL.createObjectURL(file));
  state.sizes = images.map(() => null);
  const chosen = $("chosen");
  chosen.replaceChildren();
  images.forEach((file, index) => {
    const figure = document.createElement("figure");
    const img = document.createElement("img");
    img.src = state.urls[index];
    img.alt = file.name;
    img.style.borderColor = COLOURS[index % COLOURS.length];
    img.onload = () => { state.sizes[index] = [img.naturalWidth, img.naturalHeight]; };
    const caption = document.createElement("figcaption");
    caption.textContent = `${index}: ${file.name}`;
    figure.append(img, caption);
    chosen.append(figure);
  });
  const skipped = all.length - images.length;
  const note = skipped ? ` (${skipped} file${skipped > 1 ? "s" : ""} skipped: not JPEG, PNG or WebP)` : "";
  const ok = images.length >= MIN_IMAGES && images.length <= MAX_IMAGES;
  $("estimate").disabled = !ok;
  if (ok) setStatus(`${images.length} photos ready; photo 0 is the reference.${note}`);
  else setStatus(`Choose ${MIN_IMAGES}-${MAX_IMAGES} photos of one object; ${images.length} chosen.${note}`,
    images.length > MAX_IMAGES || skipped > 0);
}

async function estimate() {
  const topK = Number.parseInt($("topk").value, 10);
  if (!(topK >= 1)) { setStatus("hypotheses per photo must be a positive whole number", true); return; }
  const form = new FormData();
  state.files.forEach((file) => form.append("images", file, file.name));
  form.append("top_k", String(topK));
  const geometry = $("geometry").checked;
  form.append("geometry", geometry ? "on" : "off");
  $("estimate").disabled = true;
  setStatus(`Estimating the poses of ${state.files.length} photos${geometry ? " with their matches" : ""}…`);
  let response, body;
  try {
    const key = $("apikey").value.trim();
    const headers = key ? { "X-API-Key": key } : {};
    response = await fetch("v1/poses", { method: "POST", body: form, headers });
    body = await response.json().catch(() => null);
  } catch (error) {
    setStatus(`Cannot reach the pose service: ${error.message}`, true);
    $("estimate").disabled = false;
    return;
  }
  $("estimate").disabled = false;
  if (!response.ok || !body || !body.images) {
    const problem = body && body.error ? `${body.error.code}: ${body.error.message}` : `HTTP ${response.status}`;
    setStatus(`The service refused the photos (${problem})`, true);
    return;
  }
  state.answer = body;
  const t = body.timing;
  const confidence = typeof body.confidence === "number" ? `, set confidence ${body.confidence.toFixed(3)}` : "";
  setStatus(`Done: ${body.images.length} photos, model ${body.model.name} ${body.model.preset} ` +
    `(${body.model.version}), ${(t.total_seconds * 1000).toFixed(0)} ms on the server${confidence}.`);
  renderResults();
  $("answer").hidden = false;
  drawScene();
}

// Geometry of one hypothesis: R (3x3 rows), t -> camera centre c = -R^T t, rotation angle in degrees.
function centre(h) {
  const R = h.rotation, t = h.translation;
  return [0, 1, 2].map((j) => -(R[0][j] * t[0] + R[1][j] * t[1] + R[2][j] * t[2]));
}

function angleDeg(h) {
  const R = h.rotation;
  const cos = Math.min(1, Math.max(-1, (R[0][0] + R[1][1] + R[2][2] - 1) / 2));
  return (Math.acos(cos) * 180) / Math.PI;
}

function cell(tag, text, className) {
  const element = document.createElement(tag);
  element.textContent = text;
  if (className) element.className = className;
  return element;
}

// The photo's modes (all M hypotheses grouped within 15°): the mass behind the best answer, a symmetry flag, and
// one row per mode (probability: its members' summed discriminator probability; spread, size, angle of its
// representative).
function modesView(image, index) {
  if (!Array.isArray(image.modes) || image.modes.length === 0) return [];
  let text = `mass within 15° of the best: ${image.mass_within_15deg.toFixed(3)}`;
  if (image.symmetric) text += " — symmetric: a far second mode of comparable mass";
  const summary = cell("p", text, image.symmetric ? "modes-summary symmetric" : "modes-summary");
  const table = document.createElement("table");
  table.className = "modes";
  const head = document.createElement("tr");
  ["mode", "probability", "", "spread", "size", "angle"].forEach((t) => head.append(cell("th", t)));
  table.append(head);
  image.modes.forEach((m, rank) => {
    const row = document.createElement("tr");
    row.className = "mode-row";
    const barCell = document.createElement("td");
    const bar = cell("span", "", "bar");
    bar.style.width = `${Math.max(2, 60 * m.probability)}px`;
    bar.style.background = COLOURS[index % COLOURS.length];
    barCell.append(bar);
    row.append(cell("td", `m${rank + 1}`), cell("td", m.probability.toFixed(4)), barCell,
      cell("td", `${m.spread_deg.toFixed(1)}°`), cell("td", String(m.size)), cell("td", `${angleDeg(m).toFixed(1)}°`));
    table.append(row);
  });
  return [summary, table];
}

// The photo with the box the model's crop was drawn around (the client's, the finder's, or the centred square),
// placed once the image has loaded and its displayed size (EXIF orientation applied, as the server does) is known.
function thumbnail(index, image) {
  const figure = document.createElement("figure");
  figure.className = "thumb";
  const frame = cell("div", "", "frame");
  const img = document.createElement("img");
  img.src = state.urls[index];
  img.alt = state.files[index].name;
  frame.append(img);
  figure.append(frame);
  if (Array.isArray(image.box)) {
    const outline = cell("div", "", `box box-${image.box_source}`);
    outline.title = BOX_TITLES[image.box_source] || "";
    const place = () => {
      const [x0, y0, x1, y1] = image.box;
      const w = img.naturalWidth, h = img.naturalHeight;
      outline.style.left = `${(100 * x0) / w}%`;
      outline.style.top = `${(100 * y0) / h}%`;
      outline.style.width = `${(100 * (x1 - x0)) / w}%`;
      outline.style.height = `${(100 * (y1 - y0)) / h}%`;
    };
    if (img.complete && img.naturalWidth) place(); else img.addEventListener("load", place);
    frame.append(outline);
    figure.append(cell("figcaption", BOX_LABELS[image.box_source] || ""));
  }
  return figure;
}

const BOX_LABELS = { client: "your box", found: "box found", centre: "centre crop" };
const BOX_TITLES = {
  client: "the box you sent",
  found: "the object as the service's box finder found it",
  centre: "no box: the largest centred square (the finder found no object)",
};

function renderResults() {
  const results = $("results");
  results.replaceChildren();
  state.answer.images.forEach((image, index) => {
    const card = document.createElement("article");
    card.className = "image-card";
    card.dataset.index = String(index);
    card.style.borderLeftColor = COLOURS[index % COLOURS.length];
    const thumb = thumbnail(index, image);
    const body = document.createElement("div");
    const title = index === 0 ? "reference (identity by definition)" : `${image.hypotheses.length} hypotheses`;
    body.append(cell("h3", `${index}: ${state.files[index].name} — ${title}`));
    // With geometry on: the inlier matches with photo 0 that the best hypothesis explains (0: too few to trust).
    if (Number.isInteger(image.geometry_inliers)) {
      const count = image.geometry_inliers;
      const text = count > 0 ? `${count} inlier matches with photo 0 explained by the best hypothesis`
        : "no inlier matches with photo 0 explained (too few matches to guide the ranking)";
      body.append(cell("p", text, count > 0 ? "inliers" : "inliers none"));
    }
    const table = document.createElement("table");
    const head = document.createElement("tr");
    // probability: the ranking's, which the rows descend by; discriminator: its softmax, what the modes sum.
    ["rank", "probability", "", "discriminator", "angle", "camera centre (x, y, z)"]
      .forEach((t) => head.append(cell("th", t)));
    table.append(head);
    const best = Math.max(...image.hypotheses.map((h) => h.probability), 1e-9);
    image.hypotheses.forEach((h, rank) => {
      const row = document.createElement("tr");
      row.className = "hyp-row";
      row.append(cell("td", String(rank + 1)), cell("td", h.probability.toFixed(4), "prob"));
      const barCell = document.createElement("td");
      const bar = cell("span", "", "bar");
      bar.style.width = `${Math.max(2, (60 * h.probability) / best)}px`;
      bar.style.background = COLOURS[index % COLOURS.length];
      barCell.append(bar);
      const discriminator = typeof h.discriminator_probability === "number"
        ? h.discriminator_probability.toFixed(4) : "—"; // a server before the field
      row.append(barCell, cell("td", discriminator, "disc"), cell("td", `${angleDeg(h).toFixed(1)}°`),
        cell("td", centre(h).map((v) => v.toFixed(2)).join(", ")));
      table.append(row);
    });
    body.append(table);
    if (index > 0) body.append(...modesView(image, index));
    card.append(thumb, body);
    results.append(card);
  });
  $("convention").textContent = `Convention: ${state.answer.camera_convention}`;
}

// ---- the 3D view: world (x, -y up, z) turned by yaw and pitch, then a perspective projection ----
function view(point, middle, radius, canvas) {
  let x = point[0] - middle[0], y = -(point[1] - middle[1]), z = point[2] - middle[2];
  const cy = Math.cos(state.yaw), sy = Math.sin(state.yaw);
  [x, z] = [cy * x + sy * z, -sy * x + cy * z];
  const cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
  [y, z] = [cp * y - sp * z, sp * y + cp * z];
  const distance = (3.2 * radius) / state.zoom;
  const focal = (0.9 * Math.min(canvas.width, canvas.height) * distance) / (2 * radius);
  const depth = Math.max(distance + z, 1e-3);
  return [canvas.width / 2 + (focal * x) / depth, canvas.height / 2 - (focal * y) / depth];
}

function frustumCorners(h, size, aspect) {
  const R = h.rotation, c = centre(h);
  const w = size / 2, hgt = size / (2 * aspect);
  return [[-w, -hgt, size], [w, -hgt, size], [w, hgt, size], [-w, hgt, size], [0, -hgt * 1.5, size]].map((p) =>
    [0, 1, 2].map((j) => R[0][j] * p[0] + R[1][j] * p[1] + R[2][j] * p[2] + c[j]));
}

function drawScene() {
  const canvas = $("scene");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!state.answer) return;
  const images = state.answer.images;
  const centres = images.map((image) => centre(image.hypotheses[0]));
  const points = [...centres, [0, 0, 0]];
  const middle = [0, 1, 2].map((j) => points.reduce((s, p) => s + p[j], 0) / points.length);
  const radius = Math.max(0.5, ...points.map((p) => Math.hypot(p[0] - middle[0], p[1] - middle[1], p[2] - middle[2])));
  const size = 0.22 * radius;
  const project = (p) => view(p, middle, radius, canvas);

  // A floor grid through the object, for depth cues (y = 0 plane, OpenCV y is down).
  ctx.strokeStyle = "#e5e7eb";
  ctx.lineWidth = 1;
  for (let i = -4; i <= 4; i += 1) {
    const step = (radius / 2) * i;
    [[[step, 0, -2 * radius], [step, 0, 2 * radius]], [[-2 * radius, 0, step], [2 * radius, 0, step]]].forEach(
      ([a, b]) => {
        const p = project([a[0] + middle[0], 0, a[2] + middle[2]]);
        const q = project([b[0] + middle[0], 0, b[2] + middle[2]]);
        ctx.beginPath(); ctx.moveTo(...p); ctx.lineTo(...q); ctx.stroke();
      });
  }
  // Other hypotheses: faint dots at their camera centres, area ~ probability.
  images.forEach((image, index) => {
    ctx.fillStyle = COLOURS[index % COLOURS.length];
    ctx.globalAlpha = 0.35;
    image.hypotheses.slice(1).forEach((h) => {
      const [u, v] = project(centre(h));
      ctx.beginPath();
      ctx.arc(u, v, 1.5 + 14 * Math.sqrt(h.probability), 0, 2 * Math.PI);
      ctx.fill();
    });
    ctx.globalAlpha = 1;
  });
  // The object.
  const [ou, ov] = project([0, 0, 0]);
  ctx.fillStyle = "#6b7280";
  ctx.font = "16px system-ui, sans-serif";
  ctx.fillText("★", ou - 6, ov + 6);
  // Best hypothesis of each photo as a frustum with an "up" tick (image top, -y).
  let drawn = 0;
  images.forEach((image, index) => {
    const h = image.hypotheses[0];
    const sizePx = state.sizes[index];
    const aspect = sizePx ? sizePx[0] / sizePx[1] : 4 / 3;
    const corners = frustumCorners(h, size, aspect).map(project);
    const apex = project(centre(h));
    ctx.strokeStyle = COLOURS[index % COLOURS.length];
    ctx.lineWidth = 2;
    ctx.beginPath();
    corners.slice(0, 4).forEach((corner) => { ctx.moveTo(...apex); ctx.lineTo(...corner); });
    ctx.moveTo(...corners[0]);
    [1, 2, 3, 0].forEach((k) => ctx.lineTo(...corners[k]));
    const topMiddle = [(corners[0][0] + corners[1][0]) / 2, (corners[0][1] + corners[1][1]) / 2];
    ctx.moveTo(...topMiddle);
    ctx.lineTo(...corners[4]);
    ctx.stroke();
    ctx.fillStyle = ctx.strokeStyle;
    ctx.font = "bold 13px system-ui, sans-serif";
    ctx.fillText(String(index), apex[0] + 5, apex[1] - 5);
    drawn += 1;
  });
  canvas.dataset.cameras = String(drawn);
}

function setUp() {
  const drop = $("drop");
  $("files").addEventListener("change", (event) => setFiles(event.target.files));
  ["dragenter", "dragover"].forEach((name) => drop.addEventListener(name, (event) => {
    event.preventDefault();
    drop.classList.add("over");
  }));
  ["dragleave", "drop"].forEach((name) => drop.addEventListener(name, () => drop.classList.remove("over")));
  drop.addEventListener("drop", (event) => { event.preventDefault(); setFiles(event.dataTransfer.files); });
  $("estimate").addEventListener("click", estimate);
  $("clear").addEventListener("click", () => {
    $("files").value = "";
    setFiles([]);
    state.answer = null;
    $("answer").hidden = true;
  });
  const canvas = $("scene");
  let dragging = null;
  canvas.addEventListener("pointerdown", (event) => { dragging = [event.clientX, event.clientY]; });
  window.addEventListener("pointerup", () => { dragging = null; });
  canvas.addEventListener("pointermove", (event) => {
    if (!dragging) return;
    state.yaw += (event.clientX - dragging[0]) * 0.01;
    state.pitch = Math.max(-1.5, Math.min(1.5, state.pitch + (event.clientY - dragging[1]) * 0.01));
    dragging = [event.clientX, event.clientY];
    drawScene();
  });
  canvas.addEventListener("wheel", (event) => {
    event.preventDefault();
    state.zoom = Math.max(0.3, Math.min(5, state.zoom * (event.deltaY < 0 ? 1.1 : 1 / 1.1)));
    drawScene();
  }, { passive: false });
}

setUp();
