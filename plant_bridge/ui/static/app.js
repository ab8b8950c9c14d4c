// The operators' page: a WebSocket from the cell service feeds a three.js scene, tables and charts.
// Everything is served by the service itself (three.js is vendored): the page needs no internet.
import * as THREE from "/static/vendor/three-cell.min.js";

const $ = (sel) => document.querySelector(sel);
const page = {
  frames: 0, bytes: 0, hello: null, twin: null, orders: [], schedule: null, alarms: null,
  control: false, actions: [], signals: {}, windowS: 600, replay: null, ws: null, lastSeq: 0,
};
window.cellPage = page; // for tests and the curious: page.linkPosition("link_6"), page.orderState(id)

// ------------------------------------------------------------------ 3D
const view = { ok: false, frames: {}, shoes: {}, meshes: {}, storageMeshes: {}, rollerSpeed: {}, rollerAngle: {} };

function poseTo(obj, p) {
  obj.position.set(p[0], p[1], p[2]);
  obj.quaternion.set(p[4], p[5], p[6], p[3]); // [w,x,y,z] -> three's (x,y,z,w)
}

function geometryOf(prim) {
  if (prim.kind === "box") return new THREE.BoxGeometry(prim.size[0], prim.size[1], prim.size[2]);
  const g = new THREE.CylinderGeometry(prim.size[0], prim.size[0], prim.size[1], 28);
  g.rotateX(Math.PI / 2); // three's cylinders stand on y; the cell's run along z
  return g;
}

function initScene() {
  const host = $("#scene");
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    $("#no3d").hidden = false;
    return;
  }
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  host.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x1a1e24);
  const camera = new THREE.PerspectiveCamera(45, 1, 0.05, 50);
  camera.up.set(0, 0, 1);
  camera.position.set(-1.6, -2.2, 2.0);
  const controls = new THREE.OrbitControls(camera, renderer.domElement);
  controls.target.set(0.25, 0, 0.7);
  controls.update();
  scene.add(new THREE.HemisphereLight(0xdfe8ff, 0x303030, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(-2, -3, 5);
  scene.add(sun);
  const grid = new THREE.GridHelper(4, 40, 0x3a4250, 0x262b33);
  grid.rotateX(Math.PI / 2);
  scene.add(grid);
  const axes = new THREE.AxesHelper(0.3);
  scene.add(axes);
  const root = new THREE.Group();
  scene.add(root);
  Object.assign(view, { ok: true, renderer, scene, camera, controls, root, host });
  const resize = () => {
    const w = host.clientWidth || 640, h = host.clientHeight || 360;
    renderer.setSize(w, h, false);
    renderer.domElement.style.width = "100%";
    renderer.domElement.style.height = "100%";
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
  };
  new ResizeObserver(resize).observe(host);
  resize();
  let last = performance.now();
  const loop = (t) => {
    const dt = Math.min(0.1, (t - last) / 1000);
    last = t;
    for (const [tool, rpm] of Object.entries(view.rollerSpeed)) {
      const f = view.frames["roller:" + tool];
      if (!f) continue;
      view.rollerAngle[tool] = ((view.rollerAngle[tool] || 0) + (rpm / 60) * 2 * Math.PI * dt) % (2 * Math.PI);
      f.quaternion.copy(f.userData.base).multiply(new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 0, 1), view.rollerAngle[tool]));
    }
    controls.update();
    renderer.render(scene, camera);
    requestAnimationFrame(loop);
  };
  requestAnimationFrame(loop);
}

function buildStatic(sc) {
  if (!view.ok) return;
  view.root.clear();
  view.frames = { base: view.root };
  for (const link of sc.links) {
    const g = new THREE.Group();
    g.name = link;
    view.root.add(g);
    view.frames[link] = g;
  }
  for (const r of sc.rollers) {
    const g = new THREE.Group();
    poseTo(g, r.pose);
    g.userData.base = g.quaternion.clone();
    view.root.add(g);
    view.frames[r.frame] = g;
  }
  for (const prim of sc.prims) {
    const c = prim.colour;
    const mat = new THREE.MeshStandardMaterial({ color: new THREE.Color(c[0], c[1], c[2]), roughness: 0.75, metalness: 0.05 });
    const mesh = new THREE.Mesh(geometryOf(prim), mat);
    poseTo(mesh, prim.pose);
    mesh.name = prim.name;
    (view.frames[prim.parent] || view.root).add(mesh);
    if (prim.group === "storage") view.storageMeshes[prim.name.split(" ")[1]] = mesh;
  }
}

function meshGeometry(payload) {
  const b64 = (s) => Uint8Array.from(atob(s), (ch) => ch.charCodeAt(0)).buffer;
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(b64(payload.positions)), 3));
  g.setIndex(new THREE.BufferAttribute(new Uint32Array(b64(payload.indices)), 1));
  g.computeVertexNormals();
  return g;
}

const shoeMaterial = () => new THREE.MeshStandardMaterial({ color: 0x5a3018, roughness: 0.55, side: THREE.DoubleSide });

function updateShoes(shoes) {
  if (!view.ok) return;
  const seen = new Set();
  for (const s of shoes) {
    seen.add(s.shoe_id);
    let obj = view.shoes[s.shoe_id];
    const geo = view.meshes[s.mesh];
    if (obj && geo && obj.userData.placeholder) { view.root.remove(obj); obj = null; }
    if (!obj) {
      obj = geo ? new THREE.Mesh(geo, shoeMaterial())
        : new THREE.Mesh(new THREE.BoxGeometry(0.27, 0.1, 0.1).translate(0.075, 0, -0.05), shoeMaterial());
      obj.userData.placeholder = !geo;
      obj.name = "shoe:" + s.shoe_id;
      view.root.add(obj);
      view.shoes[s.shoe_id] = obj;
    }
    poseTo(obj, s.pose);
  }
  for (const [id, obj] of Object.entries(view.shoes)) {
    if (!seen.has(id)) { view.root.remove(obj); delete view.shoes[id]; }
  }
}

page.linkPosition = (name) => {
  const f = view.frames[name];
  if (!f) return null;
  f.updateWorldMatrix(true, false);
  const v = new THREE.Vector3().setFromMatrixPosition(f.matrixWorld);
  return [v.x, v.y, v.z];
};
page.orderState = (id) => (page.orders.find((o) => o.order_id === id) || {}).state || null;
page.has3d = () => view.ok;

// ------------------------------------------------------------------ panels
const fmtClock = (ts) => (ts ? new Date(ts * 1000).toISOString().replace("T", " ").slice(0, 19) : "–");
const fmtDur = (s) => {
  if (s == null || !isFinite(s)) return "–";
  s = Math.max(0, Math.round(s));
  return s >= 3600 ? `${Math.floor(s / 3600)}h${String(Math.floor((s % 3600) / 60)).padStart(2, "0")}`
    : s >= 60 ? `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}` : `${s}s`;
};
const esc = (s) => String(s ?? "").replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));

function showTwin(t) {
  page.twin = t;
  $("#packml").textContent = t.packml_state || "–";
  $("#packml").className = "badge " + (t.packml_state || "");
  $("#mode").textContent = t.mode || "–";
  const r = t.robot || {};
  $("#robot-state").textContent = r.busy ? "busy" : "idle";
  $("#joints").textContent = (r.joints || []).map((q) => (q * 180 / Math.PI).toFixed(1)).join("  ");
  $("#tcp").textContent = r.tcp || "–";
  $("#command").textContent = r.command || "no command";
  if (view.ok && r.links) for (const [name, p] of Object.entries(r.links)) if (view.frames[name]) poseTo(view.frames[name], p);
  updateShoes(t.shoes || []);
  for (const [tool, v] of Object.entries(t.rollers || {})) view.rollerSpeed[tool] = Number(v.speed_rpm) || 0;
  showStorages();
}

function showStorages() {
  const t = page.twin;
  if (!t) return;
  const now = page.ts || t.ts;
  const box = $("#storages");
  if (box.children.length !== (t.storages || []).length) {
    box.innerHTML = (t.storages || []).map((s) => `<div class="slot" data-index="${s.index}"></div>`).join("");
  }
  let used = 0;
  (t.storages || []).forEach((s, i) => {
    const el = box.children[i];
    let cls = "slot", label = "free";
    if (s.in_service === false) { cls += " out"; label = "out of service"; }
    else if (s.shoe_id) {
      used++;
      const left = s.ready_at != null ? s.ready_at - now : null;
      if (left != null && left > 0) { cls += " drying"; label = fmtDur(left); } else { cls += " ready"; label = "dry"; }
    }
    el.className = cls;
    el.title = s.shoe_id ? `${s.shoe_id} — ${label}` : label;
    el.innerHTML = `<b>${s.index}</b>${s.shoe_id ? esc(s.shoe_id.slice(-10)) : ""}<br>${label}`;
    const m = view.storageMeshes[String(s.index)];
    if (m) m.material.color.set(cls.includes("drying") ? 0xd08a2c : cls.includes("ready") ? 0x3fb27f : cls.includes("out") ? 0xa03030 : 0x4c7a4c);
  });
  $("#storages-used").textContent = `${used} of ${(t.storages || []).length} in use`;
}

function showOrders(orders) {
  page.orders = orders;
  $("#orders-count").textContent = `${orders.length}`;
  $("#orders tbody").innerHTML = orders.map((o) => {
    const shoes = (o.shoes || []).map((s) => `${esc(s.shoe_id.split("-").pop())}: ${esc(s.step || "–")}${s.storage ? "@" + s.storage : ""}`).join(", ");
    // the promise against the schedule's forecast (a finished order: its finish, the status's time)
    const finish = o.predicted_finish != null ? o.predicted_finish : (o.state === "done" ? o.ts : null);
    const late = o.due != null && finish != null && finish > o.due;
    const hm = (ts) => (ts != null ? fmtClock(ts).slice(11, 16) : "–");
    return `<tr data-order-id="${esc(o.order_id)}" data-state="${esc(o.state)}" title="${esc(o.reason || "")}">` +
      `<td>${esc(o.order_id)}</td><td class="state st-${esc(o.state)}">${esc(o.state)}</td><td>${shoes}</td><td>${esc(o.plan || "")}</td>` +
      `<td class="due">${hm(o.due)}</td><td class="finish${late ? " late" : ""}" data-late="${late}">${hm(finish)}</td></tr>`;
  }).join("");
}

function showAlarms(a) {
  page.alarms = a;
  $("#alarms-open").textContent = a.open ? `${a.open} open` : "none open";
  $("#btn-ack-all").hidden = !(page.control && a.open);
  const items = a.alarms.map((x) =>
    `<li class="${x.acked ? "acked" : ""}" data-alarm-id="${esc(x.id)}"><span class="sev ${esc(x.severity)}">${esc(x.severity)}</span>` +
    `<span class="msg">${esc(x.message)}${x.count > 1 ? ` <b>×${x.count}</b>` : ""} <span class="muted">${esc(x.source)} · ${fmtClock(x.ts).slice(11)}</span></span>` +
    (x.acked ? `<span class="muted">ack</span>` : page.control ? `<button class="ack" data-ack="${esc(x.id)}">Ack</button>` : "") + "</li>");
  const infos = (a.events || []).filter((e) => e.severity === "info").slice(0, 12).map((e) =>
    `<li class="acked"><span class="sev info">info</span><span class="msg">${esc(e.message)} <span class="muted">${fmtClock(e.ts).slice(11)}</span></span></li>`);
  $("#alarms").innerHTML = items.concat(infos).join("") || `<li class="muted">no alarms</li>`;
}

// ------------------------------------------------------------------ canvases
function canvas2d(el) {
  const dpr = window.devicePixelRatio || 1;
  const w = el.clientWidth || 300, h = el.clientHeight || 120;
  if (el.width !== Math.round(w * dpr) || el.height !== Math.round(h * dpr)) { el.width = Math.round(w * dpr); el.height = Math.round(h * dpr); }
  const ctx = el.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  return [ctx, w, h];
}

const STEP_COLOURS = { visit: "#ee8c24", dry: "#b07a30", "hard-brush": "#c9b27c", "soft-brush": "#e3d7a8", sponge: "#d9b43a", "spray-gun": "#6a8fc0" };

function drawGantt() {
  const sch = page.schedule;
  const el = $("#gantt");
  const [ctx, w, h] = canvas2d(el);
  if (!sch) return;
  const ops = sch.operations || [];
  $("#schedule-source").textContent = `from the ${sch.source}; robot visit ≈ ${fmtDur(sch.visit_s)}`;
  const now = sch.now;
  const rows = ["robot"];
  const extra = new Set();
  for (const o of ops) if (o.resource !== "robot") extra.add(o.resource);
  const rank = (r) => (r.startsWith("storage") ? 2 : 1);
  rows.push(...[...extra].sort((a, b) => rank(a) - rank(b) || a.localeCompare(b, undefined, { numeric: true })));
  let t0 = now - 600, t1 = now + 600;
  for (const o of ops) { t0 = Math.min(t0, o.start); t1 = Math.max(t1, o.end); }
  t0 = Math.max(t0, now - 3600); t1 = Math.min(t1, now + 7200);
  const left = 86, top = 14, rowH = Math.max(8, Math.min(18, (h - top - 14) / rows.length));
  const x = (t) => left + ((t - t0) / (t1 - t0)) * (w - left - 8);
  ctx.font = "11px system-ui"; ctx.textBaseline = "middle";
  rows.forEach((r, i) => {
    ctx.fillStyle = i % 2 ? "#1a1e24" : "#20252d";
    ctx.fillRect(0, top + i * rowH, w, rowH);
    ctx.fillStyle = "#8a93a0";
    ctx.fillText(r.replace("storage:", "storage "), 4, top + i * rowH + rowH / 2);
  });
  const step = [60, 300, 600, 1800, 3600].find((s) => (t1 - t0) / s < 12) || 7200;
  ctx.fillStyle = "#6b7380";
  for (let t = Math.ceil(t0 / step) * step; t < t1; t += step) {
    ctx.fillRect(x(t), top, 1, rows.length * rowH);
    ctx.fillText(`${t < now ? "-" : "+"}${fmtDur(Math.abs(t - now))}`, x(t) + 2, 6);
  }
  for (const o of ops) {
    const i = rows.indexOf(o.resource);
    if (i < 0) continue;
    const xa = x(Math.max(o.start, t0)), xb = x(Math.min(o.end, t1));
    ctx.globalAlpha = o.kind === "ahead" ? 0.45 : o.kind === "done" ? 0.7 : 1;
    ctx.fillStyle = STEP_COLOURS[o.step] || STEP_COLOURS[o.resource] || "#7b8aa0";
    ctx.fillRect(xa, top + i * rowH + 2, Math.max(1.5, xb - xa), rowH - 4);
    if (o.kind === "ahead") { ctx.strokeStyle = "#e3e6ea"; ctx.setLineDash([3, 2]); ctx.strokeRect(xa, top + i * rowH + 2, Math.max(1.5, xb - xa), rowH - 4); ctx.setLineDash([]); }
    ctx.globalAlpha = 1;
    if (xb - xa > 60) { ctx.fillStyle = "#111"; ctx.fillText(String(o.shoe_id || "").slice(-12), xa + 3, top + i * rowH + rowH / 2); }
  }
  ctx.fillStyle = "#e0524a";
  ctx.fillRect(x(now), top - 4, 2, rows.length * rowH + 4);
}

const ROLLER_COLOURS = ["#ee8c24", "#4a90d9", "#3fb27f", "#c05ad0"];

function drawPlots() {
  const tools = Object.keys(page.signals);
  $("#plot-legend").innerHTML = tools.map((t, i) => {
    const last = (page.signals[t] || []).slice(-1)[0] || {};
    return `<i style="background:${ROLLER_COLOURS[i % 4]}"></i>${esc(t)} (wax: ${esc(last.wax || "none")})`;
  }).join("");
  let tEnd = 0;
  for (const t of tools) { const s = page.signals[t]; if (s.length) tEnd = Math.max(tEnd, s[s.length - 1].ts); }
  const tStart = tEnd - page.windowS;
  $("#plots-window").textContent = `last ${fmtDur(page.windowS)} of cell time`;
  for (const el of document.querySelectorAll("canvas.plot")) {
    const field = el.dataset.field;
    const [ctx, w, h] = canvas2d(el);
    let lo = Infinity, hi = -Infinity;
    for (const t of tools) for (const s of page.signals[t]) if (s[field] != null) { lo = Math.min(lo, s[field]); hi = Math.max(hi, s[field]); }
    if (!isFinite(lo)) continue;
    if (hi - lo < 1e-6) { hi += 1; lo -= 1; }
    const pad = (hi - lo) * 0.08; lo -= pad; hi += pad;
    const X = (ts) => 34 + ((ts - tStart) / page.windowS) * (w - 38);
    const Y = (v) => h - 12 - ((v - lo) / (hi - lo)) * (h - 20);
    ctx.fillStyle = "#6b7380"; ctx.font = "10px system-ui";
    ctx.fillText(hi.toPrecision(3), 2, 10); ctx.fillText(lo.toPrecision(3), 2, h - 12);
    tools.forEach((t, i) => {
      ctx.strokeStyle = ROLLER_COLOURS[i % 4]; ctx.lineWidth = 1.4; ctx.beginPath();
      let first = true;
      for (const s of page.signals[t]) {
        if (s[field] == null || s.ts < tStart) continue;
        if (first) { ctx.moveTo(X(s.ts), Y(s[field])); first = false; } else ctx.lineTo(X(s.ts), Y(s[field]));
      }
      ctx.stroke();
    });
  }
}

let drawQueued = false;
function queueDraw() {
  if (drawQueued) return;
  drawQueued = true;
  setTimeout(() => { drawQueued = false; drawGantt(); drawPlots(); }, 250);
}

// ------------------------------------------------------------------ the socket
function onHello(m) {
  page.hello = m;
  page.control = !!m.control;
  page.actions = m.actions || [];
  page.windowS = m.window_s || 600;
  page.signals = m.signals || {};
  $("#cell-id").textContent = m.scene.cell_id;
  $("#controls").hidden = !page.control;
  $("#readonly").hidden = page.control || !!m.replay;
  $("#replay").hidden = !m.replay;
  for (const [k, p] of Object.entries(m.meshes || {})) view.meshes[k] = meshGeometry(p);
  buildStatic(m.scene);
  view.shoes = {};
}

function onFrame(m) {
  page.frames++;
  page.lastSeq = m.seq;
  if (m.ts) { page.ts = m.ts; $("#clock").textContent = fmtClock(m.ts); }
  if (m.meshes) for (const [k, p] of Object.entries(m.meshes)) view.meshes[k] = meshGeometry(p);
  if (m.twin) showTwin(m.twin); else showStorages();
  if (m.orders) showOrders(m.orders);
  if (m.alarms) showAlarms(m.alarms);
  if (m.schedule) page.schedule = m.schedule;
  if (m.signals) for (const [tool, s] of Object.entries(m.signals)) {
    const arr = (page.signals[tool] = page.signals[tool] || []);
    if (arr.length && s.ts < arr[arr.length - 1].ts) arr.length = 0; // replay went back
    arr.push(s);
    while (arr.length && s.ts - arr[0].ts > page.windowS) arr.shift();
  }
  if (m.replay) showReplay(m.replay);
  queueDraw();
}

function showReplay(r) {
  page.replay = r;
  const seek = $("#seek");
  seek.max = String(r.duration_s || 1);
  if (!seek.matches(":active")) seek.value = String(r.position_s || 0);
  $("#replay-pos").textContent = `${fmtDur(r.position_s)} / ${fmtDur(r.duration_s)} s${r.finished ? " (end)" : ""}`;
  $("#btn-pause").textContent = r.paused ? "Play" : "Pause";
}

let nextId = 1;
function send(op, args = {}) {
  if (page.ws && page.ws.readyState === 1) page.ws.send(JSON.stringify({ op, args, id: nextId++ }));
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  page.ws = ws;
  ws.onopen = () => { $("#conn").textContent = "live"; $("#conn").className = "conn live"; };
  ws.onclose = () => { $("#conn").textContent = "disconnected, retrying…"; $("#conn").className = "conn"; setTimeout(connect, 1500); };
  ws.onmessage = (ev) => {
    page.bytes += ev.data.length;
    const m = JSON.parse(ev.data);
    if (m.type === "hello") onHello(m);
    else if (m.type === "frame") onFrame(m);
    else if (m.type === "result" && !m.ok) { page.lastError = m.error; $("#conn").textContent = m.error; }
    else if (m.type === "result") page.lastResult = m;
  };
}

$("#btn-hold").onclick = () => send("hold");
$("#btn-unhold").onclick = () => send("unhold");
$("#btn-ack-all").onclick = () => send("ack_alarm", { alarm_id: "all" });
$("#alarms").addEventListener("click", (ev) => { const id = ev.target.dataset && ev.target.dataset.ack; if (id) send("ack_alarm", { alarm_id: id }); });
$("#seek").addEventListener("change", (ev) => send("seek", { t: Number(ev.target.value) }));
$("#btn-pause").onclick = () => send(page.replay && page.replay.paused ? "resume" : "pause");
$("#replay-speed").onchange = (ev) => send("speed", { x: Number(ev.target.value) });
window.addEventListener("resize", queueDraw);

initScene();
connect();
