// stripeline dashboard: the last part's surface in 3-D (three.js, bundled in vendor/), turned with the mouse
// (OrbitControls). Heights come from /api/<station>/surface.json as numbers; they are never markup.
import * as THREE from "./vendor/three.module.min.js";
import { OrbitControls } from "./vendor/OrbitControls.js";

const views = new Map();   // canvas -> {renderer, scene, camera, controls, mesh}
let scaleTexture = null;   // the page's one height colour scale (/api/colorscale.png), top = highest

function texture() {
  if (!scaleTexture) {
    scaleTexture = new THREE.TextureLoader().load("/api/colorscale.png", () => redrawAll());
    scaleTexture.colorSpace = THREE.SRGBColorSpace;
  }
  return scaleTexture;
}

function redrawAll() { for (const v of views.values()) v.renderer.render(v.scene, v.camera); }

function view(canvas) {
  if (views.has(canvas)) return views.get(canvas);
  const renderer = new THREE.WebGLRenderer({canvas, antialias: true, preserveDrawingBuffer: true});
  renderer.setSize(canvas.width, canvas.height, false);
  renderer.setClearColor(0x303030);
  const scene = new THREE.Scene();
  scene.add(new THREE.AmbientLight(0xffffff, 1.2));
  const sun = new THREE.DirectionalLight(0xffffff, 2.0);
  sun.position.set(-1, -2, 3);
  scene.add(sun);
  // z up: the belt is the x-y plane, heights rise towards the viewer
  const camera = new THREE.PerspectiveCamera(40, canvas.width / canvas.height, 0.1, 10000);
  camera.up.set(0, 0, 1);
  const controls = new OrbitControls(camera, canvas);
  const v = {renderer, scene, camera, controls, mesh: null};
  controls.addEventListener("change", () => {
    renderer.render(scene, camera);
    canvas.dataset.azimuth = controls.getAzimuthalAngle().toFixed(4);
    canvas.dataset.polar = controls.getPolarAngle().toFixed(4);
  });
  canvas.dataset.gl = renderer.capabilities.isWebGL2 ? "webgl2" : "webgl";
  views.set(canvas, v);
  return v;
}

// one vertex per cell (unseen cells at belt level), one quad per 2x2 cells whose corners were all seen
function geometry(s) {
  const {rows, cols, z} = s, [px, py] = s.pitch_mm, [lo, hi] = s.scale_mm;
  const pos = new Float32Array(rows * cols * 3), uv = new Float32Array(rows * cols * 2), index = [];
  const span = Math.max(hi - lo, 1e-6);
  for (let r = 0; r < rows; r++) {
    for (let c = 0; c < cols; c++) {
      const i = r * cols + c, h = typeof z[i] === "number" ? z[i] : 0;
      pos.set([(c - cols / 2) * px, (rows / 2 - r) * py, h], 3 * i);
      uv.set([0.5, Math.min(Math.max((h - lo) / span, 0), 1)], 2 * i);
    }
  }
  const seen = (i) => typeof z[i] === "number";
  for (let r = 0; r + 1 < rows; r++) {
    for (let c = 0; c + 1 < cols; c++) {
      const a = r * cols + c, b = a + 1, d = a + cols, e = d + 1;
      if (seen(a) && seen(b) && seen(d) && seen(e)) index.push(a, d, b, b, d, e);
    }
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(pos, 3));
  g.setAttribute("uv", new THREE.BufferAttribute(uv, 2));
  g.setIndex(index);
  g.computeVertexNormals();
  return g;
}

function valid(s) {
  return s && Number.isInteger(s.rows) && Number.isInteger(s.cols) && s.rows > 0 && s.cols > 0 &&
    Array.isArray(s.z) && s.z.length === s.rows * s.cols && Array.isArray(s.pitch_mm) &&
    Array.isArray(s.scale_mm) && s.pitch_mm.every(Number.isFinite) && s.scale_mm.every(Number.isFinite);
}

async function show(canvas, station, seq) {
  let v;
  try {
    v = view(canvas);
  } catch (e) {      // no WebGL in this browser (or it is switched off): say so where the view would be
    canvas.dataset.gl = "none";
    canvas.title = "the 3-D view needs WebGL, which this browser does not offer: " + e;
    return;
  }
  const r = await fetch(`/api/${encodeURIComponent(station)}/surface.json?seq=${encodeURIComponent(seq)}`);
  if (!r.ok) return;
  const s = await r.json();
  if (!valid(s)) return;
  if (v.mesh) { v.scene.remove(v.mesh); v.mesh.geometry.dispose(); }
  v.mesh = new THREE.Mesh(geometry(s), new THREE.MeshLambertMaterial({map: texture(), side: THREE.DoubleSide}));
  v.scene.add(v.mesh);
  const w = s.cols * s.pitch_mm[0], h = s.rows * s.pitch_mm[1], size = Math.max(w, h, 1);
  // each part is framed whole; the first sets the angle, later parts keep the one the user turned to
  const dir = canvas.dataset.placed ? v.camera.position.clone().sub(v.controls.target).normalize()
    : new THREE.Vector3(0, -1.3, 1.1).normalize();
  v.controls.target.set(0, 0, 0);
  v.camera.position.copy(dir.multiplyScalar(1.9 * size));
  canvas.dataset.placed = "1";
  v.controls.update();
  v.renderer.render(v.scene, v.camera);
  canvas.dataset.seq = String(s.seq);
  canvas.dataset.triangles = String(v.mesh.geometry.index.count / 3);
  canvas.dataset.azimuth = v.controls.getAzimuthalAngle().toFixed(4);
}

window.stripelineView3d = {show};
document.dispatchEvent(new Event("stripeline-view3d"));
