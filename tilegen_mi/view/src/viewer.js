// The tilegen_mi material viewer: a tiled, relightable plane rendered with three.js.
//
// Bundled with three (scripts/build_viewer.sh) into tilegen_mi/view/assets/viewer.js, an IIFE that the page
// builder (tilegen_mi/view/page.py) inlines into viewer.html together with the maps as data URIs, so the page
// works from file:// with no network, no ES module loading and no fetch.
//
// Colour: albedo.png is sRGB (decoded by the GPU), orm.png / normal.png / height.png are linear data; shading
// is linear and the canvas is sRGB. Geometry of the flash view: scenes/flash.xml (a 4 x 4 plane at z = 0, a
// camera at (0, 0, 4) with a 53.13 degree field of view, a point light of 16 pi W/sr at the camera).
import {
  WebGLRenderer, Scene, PerspectiveCamera, OrthographicCamera, PlaneGeometry, Mesh, MeshStandardMaterial,
  ShaderMaterial, ShaderChunk, Texture, PointLight, DirectionalLight, SRGBColorSpace, NoColorSpace,
  RepeatWrapping, LinearMipmapLinearFilter, LinearFilter, PMREMGenerator, Vector2, Vector3, Raycaster,
  Plane, LinearToneMapping, Color,
} from 'three';
import { RoomEnvironment } from 'three/examples/jsm/environments/RoomEnvironment.js';

const FLASH_FOV = 53.13010235415598;   // 2 atan(2 / 4), degrees: the frame exactly covers the plane
const PLANE = 4.0;                     // side of the sample plane
const CAM_Z = 4.0;                     // camera (and flash) height
const FLASH_INTENSITY = 16 * Math.PI;  // W/sr: a white Lambertian centre pixel renders as its albedo
const MAPS = ['shaded', 'albedo', 'normal', 'height', 'roughness', 'metallic'];
const LIGHTS = ['pointer', 'flash', 'sun', 'environment'];

// ---------------------------------------------------------------------------------------------------------
// The project's shading model inside MeshStandardMaterial: Lambert + GGX with the separable Smith term and
// Schlick Fresnel (F0 = 0.04 lerped to albedo by metallic), diffuse and specular added. three's own model
// (stock) also scales the diffuse by (1 - F), adds a multiple-scattering term to the specular and uses the
// height-correlated Smith term; docs/viewer.md says how much that changes.
// ---------------------------------------------------------------------------------------------------------
function patched(chunk, pairs) {
  // the bundled chunks have their comments and blank lines stripped: match the code, whatever the spacing
  let text = ShaderChunk[chunk];
  for (const [from, to] of pairs) {
    const re = new RegExp(from.trim().split(/\s+/).map((w) => w.replace(/[.*+?^${}()|[\]\\]/g, '\\$&')).join('\\s*'), 'g');
    if (!re.test(text)) throw new Error(`tilegen viewer: three's shader chunk ${chunk} changed (no "${from}")`);
    text = text.replace(re, to);
  }
  return text;
}

const PROJECT_CHUNKS = {
  lights_physical_pars_fragment: patched('lights_physical_pars_fragment', [
    ['float gv = dotNL * sqrt( a2 + ( 1.0 - a2 ) * pow2( dotNV ) ); float gl = dotNV * sqrt( a2 + ( 1.0 - a2 ) * pow2( dotNL ) ); return 0.5 / max( gv + gl, EPSILON );',
     'float gl = dotNL + sqrt( a2 + ( 1.0 - a2 ) * pow2( dotNL ) );\n\tfloat gv = dotNV + sqrt( a2 + ( 1.0 - a2 ) * pow2( dotNV ) );\n\treturn 1.0 / max( gl * gv, EPSILON );'],
    ['reflectedLight.directDiffuse += irradiance * diffuseBRDF * ( 1.0 - F );',
     'reflectedLight.directDiffuse += irradiance * diffuseBRDF;'],
    ['float roughness = max( material.roughness, 0.045 );',
     'float roughness = max( material.roughness, 0.0316 );'],
  ]),
  lights_physical_fragment: patched('lights_physical_fragment', [
    ['material.roughness = max( roughnessFactor, 0.045 );', 'material.roughness = max( roughnessFactor, 0.0316 );'],
  ]),
  lights_fragment_begin: patched('lights_fragment_begin', [
    ['material.multiScatteringCompensation = 1.0 + material.specularColorBlended * ( 1.0 / EssMs - 1.0 );',
     'material.multiScatteringCompensation = vec3( 1.0 );'],
  ]),
};

function projectModel(material) {
  material.onBeforeCompile = (shader) => {
    for (const [name, text] of Object.entries(PROJECT_CHUNKS)) {
      const inc = `#include <${name}>`;
      if (!shader.fragmentShader.includes(inc)) throw new Error(`tilegen viewer: no ${inc} in the fragment shader`);
      shader.fragmentShader = shader.fragmentShader.split(inc).join(text);
    }
  };
  material.customProgramCacheKey = () => 'tilegen_mi-project-model';
  return material;
}

// A map shown as stored (albedo re-encoded to sRGB, data maps as their raw values), for the map views.
const MAP_VIEW_SHADER = {
  vertexShader: `varying vec2 vUv; uniform mat3 uvTransform;
    void main() { vUv = ( uvTransform * vec3( uv, 1.0 ) ).xy; gl_Position = projectionMatrix * modelViewMatrix * vec4( position, 1.0 ); }`,
  fragmentShader: `varying vec2 vUv; uniform sampler2D map; uniform int channel; uniform bool srgb;
    void main() {
      vec4 t = texture2D( map, vUv );
      vec3 c = channel < 0 ? t.rgb : vec3( t[ channel ] );
      gl_FragColor = srgb ? linearToOutputTexel( vec4( c, 1.0 ) ) : vec4( c, 1.0 );
    }`,
};

// ---------------------------------------------------------------------------------------------------------
function loadImage(src) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error('tilegen viewer: a map could not be decoded'));
    img.src = src;
  });
}

function texture(img, colorSpace) {
  const t = new Texture(img);
  t.colorSpace = colorSpace;
  t.wrapS = t.wrapT = RepeatWrapping;
  t.minFilter = LinearMipmapLinearFilter;
  t.magFilter = LinearFilter;
  t.anisotropy = 8;
  t.needsUpdate = true;
  return t;
}

function channelThumb(img, channel) {
  const c = document.createElement('canvas');
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  const g = c.getContext('2d');
  g.drawImage(img, 0, 0);
  const d = g.getImageData(0, 0, c.width, c.height);
  for (let i = 0; i < d.data.length; i += 4) {
    const v = d.data[i + channel];
    d.data[i] = d.data[i + 1] = d.data[i + 2] = v;
  }
  g.putImageData(d, 0, 0);
  return c.toDataURL('image/png');
}

function parseHash() {
  const out = {};
  for (const part of location.hash.replace(/^#/, '').split('&')) {
    if (!part) continue;
    const [k, v = ''] = part.split('=');
    out[decodeURIComponent(k)] = decodeURIComponent(v);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------------
class Viewer {
  constructor(data, root) {
    this.data = data;
    this.root = root;
    this.lightScale = Number(data.light_scale ?? 1);
    this.state = {
      tile: Math.min(8, Math.max(1, Number(data.tile ?? 4))), light: 'pointer', height: 1.5, elevation: 20,
      azimuth: 180, exposure: 1, map: 'shaded', camera: 'perspective', model: 'project', zoom: 1,
      panX: 0, panY: 0, pointerX: 0, pointerY: 0, size: 0, dpr: 0,
    };
  }

  async init() {
    const d = this.data;
    const [albedo, orm, normal, height] = await Promise.all(
      ['albedo', 'orm', 'normal', 'height'].map((k) => loadImage(d.maps[k])));
    this.images = { albedo, orm, normal, height };
    this.tex = {
      albedo: texture(albedo, SRGBColorSpace), orm: texture(orm, NoColorSpace),
      normal: texture(normal, NoColorSpace), height: texture(height, NoColorSpace),
    };
    const q = this.root.querySelector.bind(this.root);
    this.canvas = q('#tg-canvas');
    this.renderer = new WebGLRenderer({ canvas: this.canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.outputColorSpace = SRGBColorSpace;
    this.renderer.toneMapping = LinearToneMapping;   // exposure, then clamp: no curve
    this.envMap = null;   // made on first use: prefiltering the room takes seconds on a software GPU

    const params = (t) => ({
      map: t.albedo, roughnessMap: t.orm, metalnessMap: t.orm, normalMap: t.normal,
      roughness: 1, metalness: 1, color: new Color(1, 1, 1),
    });
    this.materials = {
      project: projectModel(new MeshStandardMaterial(params(this.tex))),
      stock: new MeshStandardMaterial(params(this.tex)),
    };
    this.mapView = new ShaderMaterial({
      uniforms: { map: { value: this.tex.albedo }, channel: { value: -1 }, srgb: { value: true },
                  uvTransform: { value: this.tex.albedo.matrix } },
      vertexShader: MAP_VIEW_SHADER.vertexShader, fragmentShader: MAP_VIEW_SHADER.fragmentShader,
    });
    this.scene = new Scene();
    this.scene.background = new Color(0x202020);
    this.plane = new Mesh(new PlaneGeometry(PLANE, PLANE), this.materials.project);
    this.scene.add(this.plane);
    this.point = new PointLight(0xffffff, FLASH_INTENSITY, 0, 2);
    this.sun = new DirectionalLight(0xffffff, Math.PI);
    this.scene.add(this.point, this.sun, this.sun.target);
    this.cameras = {
      perspective: new PerspectiveCamera(FLASH_FOV, 1, 0.01, 100),
      orthographic: new OrthographicCamera(-PLANE / 2, PLANE / 2, PLANE / 2, -PLANE / 2, 0.01, 100),
    };
    this.raycaster = new Raycaster();
    this.ground = new Plane(new Vector3(0, 0, 1), 0);
    if (d.capture) this.initCapture(q);
    this.initControls(q);
    this.set(Object.fromEntries(Object.entries(parseHash()).filter(([k]) => k in this.state)));
  }

  // the photo beside the re-render under the capture's light (flash geometry, one tile, its light scale)
  initCapture(q) {
    const c = q('#tg-rerender');
    this.capture = { canvas: c, renderer: new WebGLRenderer({ canvas: c, antialias: true, preserveDrawingBuffer: true }) };
    const r = this.capture.renderer;
    r.outputColorSpace = SRGBColorSpace;
    r.toneMapping = LinearToneMapping;
    r.setPixelRatio(1);
    const side = Number(this.data.capture.size || 256);
    r.setSize(side, side, false);
    const tex = {};
    for (const [k, t] of Object.entries(this.tex)) { tex[k] = t.clone(); tex[k].needsUpdate = true; }
    const scene = new Scene();
    const mat = projectModel(new MeshStandardMaterial({
      map: tex.albedo, roughnessMap: tex.orm, metalnessMap: tex.orm, normalMap: tex.normal, roughness: 1, metalness: 1 }));
    scene.add(new Mesh(new PlaneGeometry(PLANE, PLANE), mat));
    const flash = new PointLight(0xffffff, FLASH_INTENSITY * this.lightScale, 0, 2);
    flash.position.set(0, 0, CAM_Z);
    scene.add(flash);
    const cam = new PerspectiveCamera(FLASH_FOV, 1, 0.01, 100);
    cam.position.set(0, 0, CAM_Z);
    this.capture.scene = scene;
    this.capture.camera = cam;
  }

  initControls(q) {
    const bind = (id, key, parse = Number) => {
      const el = q(id);
      if (!el) return;
      el.addEventListener('input', () => this.set({ [key]: parse(el.value) }));
      this.inputs = this.inputs || {};
      this.inputs[key] = el;
    };
    bind('#tg-tile', 'tile'); bind('#tg-height', 'height'); bind('#tg-elevation', 'elevation');
    bind('#tg-exposure', 'exposure'); bind('#tg-light', 'light', String); bind('#tg-camera', 'camera', String);
    bind('#tg-model', 'model', String);
    for (const el of this.root.querySelectorAll('[data-map]')) {
      el.addEventListener('click', () => this.set({ map: el.dataset.map }));
    }
    q('#tg-thumb-roughness').src = channelThumb(this.images.orm, 1);
    q('#tg-thumb-metallic').src = channelThumb(this.images.orm, 2);
    const c = this.canvas;
    let drag = null;
    c.addEventListener('pointerdown', (e) => { drag = { x: e.clientX, y: e.clientY, panX: this.state.panX, panY: this.state.panY }; c.setPointerCapture(e.pointerId); });
    c.addEventListener('pointerup', (e) => { drag = null; c.releasePointerCapture(e.pointerId); });
    c.addEventListener('pointermove', (e) => {
      const r = c.getBoundingClientRect();
      const nx = ((e.clientX - r.left) / r.width) * 2 - 1;
      const ny = -(((e.clientY - r.top) / r.height) * 2 - 1);
      if (drag) {   // pan: drag moves the material with the pointer
        const k = PLANE / (r.width * this.state.zoom);
        this.set({ panX: drag.panX - (e.clientX - drag.x) * k, panY: drag.panY + (e.clientY - drag.y) * k });
      } else {
        this.set({ pointerX: nx, pointerY: ny });
      }
    });
    c.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.set({ zoom: Math.min(16, Math.max(0.25, this.state.zoom * Math.exp(-e.deltaY * 0.001))) });
    }, { passive: false });
    q('#tg-reset').addEventListener('click', () => this.set({ zoom: 1, panX: 0, panY: 0 }));
    window.addEventListener('resize', () => this.set({}));
  }

  set(changes) {
    for (const [k, v] of Object.entries(changes)) {
      if (!(k in this.state)) throw new Error(`tilegen viewer: unknown setting ${k}`);
      this.state[k] = typeof this.state[k] === 'number' ? Number(v) : String(v);
    }
    const s = this.state;
    s.tile = Math.round(Math.min(8, Math.max(1, s.tile)));
    if (!LIGHTS.includes(s.light)) throw new Error(`tilegen viewer: unknown light ${s.light}`);
    if (!MAPS.includes(s.map)) throw new Error(`tilegen viewer: unknown map ${s.map}`);
    for (const [key, el] of Object.entries(this.inputs || {})) if (String(el.value) !== String(s[key])) el.value = s[key];
    this.render();
  }

  camera() {
    const s = this.state;
    const cam = this.cameras[s.camera] || this.cameras.perspective;
    cam.position.set(s.panX, s.panY, CAM_Z);
    cam.zoom = s.zoom;
    cam.updateProjectionMatrix();
    cam.updateMatrixWorld();
    return cam;
  }

  layout() {
    const s = this.state;
    const side = s.size > 0 ? s.size : Math.max(128, Math.min(this.canvas.parentElement.clientWidth || 640, 900));
    const dpr = s.dpr > 0 ? s.dpr : Math.min(window.devicePixelRatio || 1, 2);
    this.renderer.setPixelRatio(dpr);
    const cur = this.renderer.getSize(new Vector2());
    if (cur.x !== side || cur.y !== side) this.renderer.setSize(side, side);
  }

  render() {
    const s = this.state;
    this.layout();
    for (const t of Object.values(this.tex)) t.repeat.set(s.tile, s.tile), t.updateMatrix();
    const cam = this.camera();
    this.renderer.toneMappingExposure = s.exposure;
    if (s.map === 'shaded') {
      this.plane.material = this.materials[s.model] || this.materials.project;
    } else {
      const src = { albedo: 'albedo', normal: 'normal', height: 'height', roughness: 'orm', metallic: 'orm' }[s.map];
      const u = this.mapView.uniforms;
      u.map.value = this.tex[src];
      u.uvTransform.value = this.tex[src].matrix;
      u.channel.value = { roughness: 1, metallic: 2 }[s.map] ?? -1;
      u.srgb.value = s.map === 'albedo';
      this.plane.material = this.mapView;
    }
    this.point.visible = s.light === 'pointer' || s.light === 'flash';
    this.sun.visible = s.light === 'sun';
    if (s.light === 'environment' && !this.envMap) {
      const pmrem = new PMREMGenerator(this.renderer);
      this.envMap = pmrem.fromScene(new RoomEnvironment(), 0.04, 0.1, 100, { size: 64 }).texture;  // a soft room: 64 px faces
      pmrem.dispose();
    }
    this.scene.environment = s.light === 'environment' ? this.envMap : null;
    if (s.light === 'flash') {   // the photo's flash: 16 pi W/sr at the camera
      this.point.intensity = FLASH_INTENSITY * this.lightScale;
      this.point.position.copy(cam.position);
    } else if (s.light === 'pointer') {   // pi h^2 W/sr: the irradiance under it is the flash's at the centre
      this.point.intensity = Math.PI * s.height * s.height * this.lightScale;
      this.raycaster.setFromCamera(new Vector2(s.pointerX, s.pointerY), cam);
      const hit = this.raycaster.ray.intersectPlane(this.ground, new Vector3()) || new Vector3();
      this.point.position.set(hit.x, hit.y, s.height);
    }
    const el = (s.elevation * Math.PI) / 180, az = (s.azimuth * Math.PI) / 180;
    this.sun.position.set(Math.cos(el) * Math.cos(az), Math.cos(el) * Math.sin(az), Math.sin(el)).multiplyScalar(10);
    this.renderer.render(this.scene, cam);
    if (this.capture) this.capture.renderer.render(this.capture.scene, this.capture.camera);
    const info = this.root.querySelector('#tg-state');
    if (info) info.textContent = `${s.tile}x${s.tile} tiles, light ${s.light}` +
      (s.light === 'pointer' ? ` at (${this.point.position.x.toFixed(2)}, ${this.point.position.y.toFixed(2)}, ${s.height})` : '') +
      `, ${s.model === 'stock' ? "three.js's own model" : 'project model'}`;
  }

  pixels(which = 'main') {
    const c = which === 'capture' ? this.capture.canvas : this.canvas;
    this.render();
    return c.toDataURL('image/png');
  }
}

async function start() {
  const el = document.getElementById('tilegen-data');
  const viewer = new Viewer(JSON.parse(el.textContent), document);
  window.tilegenViewer = viewer;
  await viewer.init();
  document.body.dataset.ready = '1';
  return viewer;
}

window.tilegenViewerReady = start().catch((e) => {
  window.tilegenViewerFailed = true;
  console.error(String(e && e.stack || e));
});
