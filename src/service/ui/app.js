// The focusreg viewer: lists the registry's models, uploads models and scenes, runs a
// registration through the HTTP API and draws the scene with every instance placed by its pose.
// Plain ES modules on the vendored three.js; nothing is fetched from outside the server.

import * as THREE from 'three';
import { OrbitControls } from '/ui/vendor/three/OrbitControls.js';

const $ = (id) => document.getElementById(id);
const STAGES = ['queue', 'preprocess', 'focus', 'match', 'refine', 'total'];
const BACKGROUND = 0x1b1e23;

// The colour of instance k: the palette of `focusreg register --overlay`
// (src/pipeline/overlay.rs, instance_colour): golden-ratio hue steps, s = 0.85, v = 0.95.
export function instanceColour(k) {
  const h = ((k * 0.618033988749895) % 1) * 6;
  const s = 0.85, v = 0.95, c = v * s;
  const x = c * (1 - Math.abs((h % 2) - 1));
  const m = v - c;
  const rgb = [[c, x, 0], [x, c, 0], [0, c, x], [0, x, c], [x, 0, c], [c, 0, x]][Math.min(5, Math.floor(h))];
  return rgb.map((u) => Math.round((u + m) * 255));
}

const state = {
  model: null,          // the selected model's view (GET /v1/models/{id})
  modelPoints: new Map(), // "id@version" -> Float32Array of model samples
  instances: [],
  objects: [],          // THREE.Points of each instance, same order
  pointSize: 1,         // their PointsMaterial size
  selected: -1,
};
// What the browser test reads: frames rendered, and whether a result has been drawn.
window.__viewer = { frames: 0, drawn: false, webgl: null };

// ------------------------------------------------------------------------------------------
// HTTP
// ------------------------------------------------------------------------------------------

// The API key of a server with access control: asked for when the server answers 401, kept
// for this tab only (sessionStorage), sent as `Authorization: Bearer <key>`.
const KEY_STORE = 'focusreg-api-key';

function apiKey() {
  return sessionStorage.getItem(KEY_STORE) ?? '';
}

function askForKey(why) {
  $('key-section').hidden = false;
  $('api-key').focus();
  setStatus(why, true);
}

async function api(method, path, body) {
  const headers = body ? { 'content-type': 'application/octet-stream' } : {};
  if (apiKey()) headers.authorization = `Bearer ${apiKey()}`;
  const r = await fetch(path, { method, body, headers });
  if (!r.ok) {
    let msg = `HTTP ${r.status}`;
    try {
      const j = await r.json();
      msg = `${j.kind}: ${j.error}`;
    } catch { /* not a JSON error body */ }
    if (r.status === 401) askForKey(`this server needs an API key (${msg})`);
    throw new Error(msg);
  }
  return r;
}

function useKey() {
  sessionStorage.setItem(KEY_STORE, $('api-key').value.trim());
  $('api-key').value = '';
  $('key-state').textContent = apiKey() ? 'key set for this tab' : 'no key';
  return loadModels().then(() => setStatus('models loaded'));
}

/// Packed little-endian float32 xyz from base64 (the scene of `include=scene`).
function xyzFromBase64(b64) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Float32Array(bytes.buffer);
}

function setStatus(text, isError = false) {
  const el = $('status');
  el.textContent = text;
  el.classList.toggle('error', isError);
}

// ------------------------------------------------------------------------------------------
// Models
// ------------------------------------------------------------------------------------------

function fmtDiameter(d) {
  return d == null ? '–' : `${(d * 1000).toFixed(1)} mm`;
}

async function loadModels() {
  const { models } = await (await api('GET', '/v1/models')).json();
  const body = $('models').tBodies[0];
  body.replaceChildren();
  for (const m of models) {
    const tr = document.createElement('tr');
    tr.dataset.id = m.id;
    tr.dataset.status = m.status;
    const versions = m.pending_version ? `v${m.version} (v${m.pending_version} next)` : `v${m.version}`;
    for (const text of [m.id, m.status, fmtDiameter(m.diameter_m), versions]) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.appendChild(td);
    }
    if (m.error) tr.title = m.error;
    if (state.model && state.model.id === m.id) {
      tr.classList.add('selected');
      state.model = m;
    }
    tr.addEventListener('click', () => selectModel(m));
    body.appendChild(tr);
  }
  if (!state.model) {
    const ready = models.find((m) => m.status === 'ready');
    if (ready) selectModel(ready);
  }
}

function selectModel(m) {
  state.model = m;
  $('selected-model').textContent = `${m.id} (${m.status})`;
  for (const tr of $('models').tBodies[0].rows) tr.classList.toggle('selected', tr.dataset.id === m.id);
}

async function uploadModel() {
  const file = $('model-file').files[0];
  if (!file) return setStatus('choose a model file first', true);
  const id = $('model-id').value.trim() || file.name.replace(/\.[^.]*$/, '').replace(/[^A-Za-z0-9._-]/g, '_');
  setStatus(`uploading ${id} …`);
  const units = encodeURIComponent($('model-units').value);
  await api('PUT', `/v1/models/${encodeURIComponent(id)}?units=${units}`, await file.arrayBuffer());
  setStatus(`preparing ${id} …`);
  for (;;) {
    const m = await (await api('GET', `/v1/models/${encodeURIComponent(id)}`)).json();
    if (m.status !== 'pending') {
      await loadModels();
      if (m.status === 'ready') {
        selectModel(m);
        return setStatus(`${id} v${m.version} ready`);
      }
      return setStatus(`${id}: ${m.error || m.status}`, true);
    }
    await new Promise((res) => setTimeout(res, 400));
  }
}

// ------------------------------------------------------------------------------------------
// 3D view
// ------------------------------------------------------------------------------------------

const view = $('view');
const renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio);
renderer.setClearColor(BACKGROUND);
view.appendChild(renderer.domElement);
window.__viewer.webgl = renderer.capabilities.isWebGL2 ? 'webgl2' : 'webgl1';

const world = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(50, 1, 0.001, 100);
// Scenes are in the camera frame (OpenCV: x right, y down, z forward); start from the sensor.
camera.up.set(0, -1, 0);
const controls = new OrbitControls(camera, renderer.domElement);
controls.addEventListener('change', render);
let sceneObject = null;

function render() {
  renderer.render(world, camera);
  window.__viewer.frames += 1;
}

function resize() {
  const w = Math.max(1, view.clientWidth), h = Math.max(1, view.clientHeight);
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  render();
}
new ResizeObserver(resize).observe(view);

function geometryOf(xyz) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(xyz, 3));
  g.computeBoundingSphere();
  return g;
}

// PointsMaterial's size (with attenuation) for points `metres` wide: three scales by
// (height / 2) / depth, the true projection by (height / 2) / (depth * tan(fov / 2)).
function worldSize(metres) {
  return metres / Math.tan(THREE.MathUtils.degToRad(camera.fov / 2));
}

// The scene in greys by depth (near = light) so that its shape reads without lighting. In the
// camera frame the sensor looks along +z; in a robot's base frame (z up) the view is from above.
function drawScene(xyz, zUp) {
  const g = geometryOf(xyz);
  let zmin = Infinity, zmax = -Infinity;
  for (let i = 2; i < xyz.length; i += 3) {
    zmin = Math.min(zmin, xyz[i]);
    zmax = Math.max(zmax, xyz[i]);
  }
  const colours = new Float32Array(xyz.length);
  const span = zmax - zmin || 1;
  for (let i = 0; i < xyz.length; i += 3) {
    const v = 0.12 + 0.45 * (zUp ? xyz[i + 2] - zmin : zmax - xyz[i + 2]) / span;
    colours[i] = colours[i + 1] = colours[i + 2] = v;
  }
  g.setAttribute('color', new THREE.BufferAttribute(colours, 3));
  g.computeBoundingBox();
  const box = g.boundingBox, center = box.getCenter(new THREE.Vector3()), size = box.getSize(new THREE.Vector3());
  // Points a little wider than their spacing (a scan covers about its x-y box) so that the
  // surface looks closed at any zoom.
  const spacing = Math.sqrt((size.x * size.y) / (xyz.length / 3)) || 1e-3;
  sceneObject = new THREE.Points(g, new THREE.PointsMaterial({ size: worldSize(1.4 * spacing), vertexColors: true }));
  world.add(sceneObject);
  // Look at the scene from the sensor's side (along +z), its box filling the view.
  const t = Math.tan(THREE.MathUtils.degToRad(camera.fov / 2));
  const d = 1.08 * Math.max(size.y / 2 / t, size.x / 2 / (t * camera.aspect));
  const radius = g.boundingSphere.radius;
  controls.target.copy(center);
  camera.near = radius / 100;
  camera.far = radius * 100;
  camera.position.set(center.x, center.y, zUp ? box.max.z + d : box.min.z - d);
  camera.updateProjectionMatrix();
  controls.update();
}

function drawInstances(modelXyz, instances, voxel) {
  const g = geometryOf(modelXyz);
  state.pointSize = worldSize(1.2 * voxel);
  state.objects = instances.map((inst, k) => {
    const [r, gr, b] = instanceColour(k);
    const material = new THREE.PointsMaterial({ size: state.pointSize });
    material.color.setRGB(r / 255, gr / 255, b / 255, THREE.SRGBColorSpace);
    const obj = new THREE.Points(g, material);
    obj.matrixAutoUpdate = false;
    obj.matrix.set(...inst.pose); // row-major model -> scene, as Matrix4.set takes it
    obj.userData.index = k;
    world.add(obj);
    return obj;
  });
}

function clearWorld() {
  for (const o of [sceneObject, ...state.objects]) {
    if (!o) continue;
    world.remove(o);
    o.material.dispose();
  }
  if (sceneObject) sceneObject.geometry.dispose();
  if (state.objects.length) state.objects[0].geometry.dispose();
  sceneObject = null;
  state.objects = [];
}

// Clicking (not dragging) a placed instance in the view selects it.
const raycaster = new THREE.Raycaster();
let downAt = null;
renderer.domElement.addEventListener('pointerdown', (e) => { downAt = [e.clientX, e.clientY]; });
renderer.domElement.addEventListener('pointerup', (e) => {
  if (!downAt || Math.hypot(e.clientX - downAt[0], e.clientY - downAt[1]) > 4 || !state.objects.length) return;
  const rect = renderer.domElement.getBoundingClientRect();
  const ndc = new THREE.Vector2(((e.clientX - rect.left) / rect.width) * 2 - 1, -((e.clientY - rect.top) / rect.height) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  raycaster.params.Points.threshold = ((state.model?.diameter_m ?? 0.05) * (state.toUnits ?? 1)) / 20;
  const hit = raycaster.intersectObjects(state.objects, false)[0];
  if (hit) selectInstance(hit.object.userData.index);
});

// ------------------------------------------------------------------------------------------
// Registration
// ------------------------------------------------------------------------------------------

async function modelPoints(id, version) {
  const key = `${id}@${version}`;
  if (!state.modelPoints.has(key)) {
    const buf = await (await api('GET', `/v1/models/${encodeURIComponent(id)}/points`)).arrayBuffer();
    state.modelPoints.set(key, new Float32Array(buf));
  }
  return state.modelPoints.get(key);
}

async function register() {
  const file = $('scene-file').files[0];
  if (!state.model) return setStatus('select a ready model first', true);
  if (!file) return setStatus('choose a scene file first', true);
  const id = state.model.id;
  const q = new URLSearchParams({
    max_instances: $('max-instances').value,
    min_confidence: $('min-confidence').value,
    include: 'scene',
    sort: $('sort').value,
  });
  // Empty: the named camera's units (metres without one).
  if ($('scene-units').value) q.set('units', $('scene-units').value);
  if ($('camera').value.trim()) q.set('camera', $('camera').value.trim());
  // Spaces or commas between the numbers; empty means none.
  for (const name of ['camera-pose', 'roi']) {
    const v = $(name).value.trim().split(/[\s,]+/).filter(Boolean).join(',');
    if (v) q.set(name.replace('-', '_'), v);
  }
  setStatus(`registering ${file.name} against ${id} …`);
  $('register').disabled = true;
  try {
    // One call: the registration and the scene as the server decoded it.
    const body = await file.arrayBuffer();
    const result = await (await api('POST', `/v1/models/${encodeURIComponent(id)}/register?${q}`, body)).json();
    const sceneXyz = xyzFromBase64(result.scene.xyz_f32_base64);
    // The model's samples are in metres; poses and the scene are in the scene's units.
    const toUnits = 1 / ({ m: 1, cm: 0.01, mm: 0.001, in: 0.0254 }[result.units] ?? 1);
    state.toUnits = toUnits;
    const modelXyz = (await modelPoints(id, result.model_version)).map((v) => v * toUnits);
    // The served version's sizes (the listed view may predate its preparation).
    const view = await (await api('GET', `/v1/models/${encodeURIComponent(id)}`)).json();
    clearWorld();
    drawScene(sceneXyz, result.frame === 'base');
    drawInstances(modelXyz, result.instances, toUnits * (view.voxel_size_m ?? (view.diameter_m ?? 0.05) / 40));
    showResult(result, sceneXyz.length / 3);
    render();
    window.__viewer.drawn = true;
    window.__viewer.frame = result.frame;
    window.__viewer.units = result.units;
    window.__viewer.registrations = (window.__viewer.registrations ?? 0) + 1;
    setStatus(`${result.instances.length} instances of ${id} v${result.model_version} (${result.method}) in ${result.timing_ms.total.toFixed(0)} ms`);
  } finally {
    $('register').disabled = false;
  }
}

function showResult(result, scenePoints) {
  state.instances = result.instances;
  state.selected = -1;
  $('result').hidden = false;
  $('pose').hidden = true;
  const tbody = $('timing').tBodies[0];
  tbody.replaceChildren();
  for (const stage of STAGES) {
    const tr = tbody.insertRow();
    tr.dataset.stage = stage;
    tr.insertCell().textContent = stage;
    tr.insertCell().textContent = (result.timing_ms[stage] ?? 0).toFixed(1);
  }
  $('instance-count').textContent = `(${result.instances.length}; scene ${scenePoints} points)`;
  const list = $('instances');
  list.replaceChildren();
  result.instances.forEach((inst, k) => {
    const li = document.createElement('li');
    li.dataset.index = k;
    li.dataset.confidence = inst.confidence;
    const sw = document.createElement('span');
    sw.className = 'swatch';
    sw.style.background = `rgb(${instanceColour(k).join(',')})`;
    const label = document.createElement('span');
    label.textContent = `#${k + 1}  confidence ${inst.confidence.toFixed(3)}  inliers ${inst.inlier_ratio.toFixed(2)}`;
    li.append(sw, label);
    li.addEventListener('click', () => selectInstance(k));
    list.appendChild(li);
  });
}

function selectInstance(k) {
  state.selected = k;
  const inst = state.instances[k];
  [...$('instances').children].forEach((li, i) => li.classList.toggle('selected', i === k));
  state.objects.forEach((o, i) => { o.material.size = state.pointSize * (i === k ? 1.6 : 1); });
  const rows = [0, 1, 2, 3].map((r) => inst.pose.slice(4 * r, 4 * r + 4).map((v) => v.toFixed(6).padStart(10)).join(' '));
  $('pose-title').textContent = `#${k + 1}`;
  $('pose-matrix').textContent = rows.join('\n');
  $('pose-extra').textContent =
    `confidence ${inst.confidence.toFixed(4)}, inlier ratio ${inst.inlier_ratio.toFixed(3)}, ` +
    `center [${inst.center.map((v) => v.toFixed(4)).join(', ')}] m`;
  $('pose').hidden = false;
  render();
}

// ------------------------------------------------------------------------------------------

const guard = (f) => () => f().catch((e) => setStatus(e.message, true));
$('refresh-models').addEventListener('click', guard(loadModels));
$('upload').addEventListener('click', guard(uploadModel));
$('register').addEventListener('click', guard(register));
$('use-key').addEventListener('click', guard(useKey));
$('key-state').textContent = apiKey() ? 'key set for this tab' : 'no key';
if (apiKey()) $('key-section').hidden = false;
guard(loadModels)();
