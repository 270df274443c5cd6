// srbf web viewer: relights a bundle written by `srbf export-web` in a WebGL2 fragment
// shader.  The model is srbf.relight's: SRBF lobes as the CPU kernel's polynomial
// p(t)^(2^m) or real SH, directional (eq. 24), point (inverse_square I/(d²E) or inverse
// I/(dE)) and Mitsuba spot lights.  Pass 1 writes linear RGB into a float framebuffer
// (readPixels() returns it); pass 2 tone-maps it exactly as `srbf relight -o OUT.png`:
// x·2^exposure, clamp to [0, 1], the sRGB curve, 8 bits.  No network, no build step.

const $ = (id) => document.getElementById(id);

const VERT = `#version 300 es
in vec2 pos;
void main() { gl_Position = vec4(pos, 0.0, 1.0); }`;

const RELIGHT = `#version 300 es
precision highp float; precision highp int;
precision highp sampler2D; precision highp sampler2DArray;
uniform sampler2DArray maps;   // k layers of H×W RGB, image rows top first
uniform sampler2D geom;        // xyz world position, a coverage
layout(std140) uniform MLP { vec4 mlp[1024]; };  // neural: the decoder's weights (each layer's W row-major, then b), 4 per vec4
uniform int nLayers, dims[9];  // neural: layers and their widths (dims[0] = code + 3, dims[nLayers] = 3)
uniform float nscale;          // neural: the images' scale
uniform sampler2D params;      // row 0: SRBF centres; 1: u8 offsets; 2: u8 scales; 3: SH K factors; 4: this frame's basis values (directional)
uniform int K, kind, lightType, falloff, hasGeom, u8, lmax, pdeg, ppow;
uniform vec3 Ldir, S, I, spotAxis, frameA, frameB, frameP;
uniform float cutoff, beam, invWidth, pscale, poff, minCos;
uniform float pcoef[24];
out vec4 outColor;

vec3 mapAt(ivec2 p, int i) {
  vec3 v = texelFetch(maps, ivec3(p, i), 0).rgb;
  if (u8 == 1) v = texelFetch(params, ivec2(i, 1), 0).rgb + texelFetch(params, ivec2(i, 2), 0).rgb * v;
  return v;
}

float lobe(vec3 L, int i) {
  vec3 C = texelFetch(params, ivec2(i, 0), 0).rgb;
  float t = max(dot(L, C) * pscale + poff, -1.0);  // below cos 5Δ the lobe is < 4e-6
  float acc = pcoef[pdeg];
  for (int j = pdeg - 1; j >= 0; --j) acc = acc * t + pcoef[j];
  for (int m = 0; m < ppow; ++m) acc *= acc;
  return acc;
}

vec3 ptmSum(vec3 L, ivec2 p) {  // PTM: lu², lv², lu·lv, lu, lv, 1 of the light in the basis frame, as srbf.PTMBasis
  float u = dot(L, frameA), v = dot(L, frameB);
  return u * u * mapAt(p, 0) + v * v * mapAt(p, 1) + u * v * mapAt(p, 2) + u * mapAt(p, 3) + v * mapAt(p, 4) + mapAt(p, 5);
}

vec3 shSum(vec3 L, ivec2 p) {  // real SH without the Condon-Shortley phase, as srbf.SHBasis; HSH (kind 2): cos θ' = 2 cos θ − 1
  float x = dot(L, frameA), y = dot(L, frameB), z = clamp(dot(L, frameP), -1.0, 1.0);
  if (kind == 2) z = 2.0 * max(z, minCos) - 1.0;
  float phi = atan(y, x), s = sqrt(max(0.0, 1.0 - z * z));
  vec3 acc = vec3(0.0);
  float pmm = 1.0;
  for (int m = 0; m <= lmax; ++m) {
    if (m > 0) pmm *= float(2 * m - 1) * s;
    float prev = 0.0, plm = pmm;
    float cm = cos(float(m) * phi) * 1.4142135623730951, sm = sin(float(m) * phi) * 1.4142135623730951;
    for (int l = m; l <= lmax; ++l) {
      if (l == m + 1) { prev = plm; plm = z * float(2 * m + 1) * pmm; }
      else if (l > m + 1) { float nxt = (float(2 * l - 1) * z * plm - float(l + m - 1) * prev) / float(l - m); prev = plm; plm = nxt; }
      float Kp = texelFetch(params, ivec2(l * l + l + m, 3), 0).r * plm;
      if (m == 0) acc += Kp * mapAt(p, l * l + l);
      else acc += Kp * (cm * mapAt(p, l * l + l + m) + sm * mapAt(p, l * l + l - m));
    }
  }
  return acc;
}

float wAt(int i) { return mlp[i >> 2][i & 3]; }

vec3 neural(vec3 L, ivec2 p) {  // srbf.model.neural.NeuralBasis.render: MLP([code, L in the basis frame]) · scale, ELU between layers
  float x[64], y[64];
  int code = dims[0] - 3;
  for (int i = 0; i < K; ++i) { vec3 v = mapAt(p, i); x[3 * i] = v.r; x[3 * i + 1] = v.g; x[3 * i + 2] = v.b; }
  x[code] = dot(L, frameA); x[code + 1] = dot(L, frameB); x[code + 2] = dot(L, frameP);
  int off = 0;
  for (int l = 0; l < nLayers; ++l) {
    int ni = dims[l], no = dims[l + 1];
    for (int o = 0; o < no; ++o) {
      float acc = wAt(off + ni * no + o);
      for (int j = 0; j < ni; ++j) acc += x[j] * wAt(off + j * no + o);
      y[o] = acc;
    }
    off += ni * no + no;
    bool last = l == nLayers - 1;
    for (int o = 0; o < no; ++o) x[o] = (last || y[o] > 0.0) ? y[o] : exp(y[o]) - 1.0;
  }
  return vec3(x[0], x[1], x[2]) * nscale;
}

void main() {
  ivec2 p = ivec2(gl_FragCoord.xy);  // framebuffer row r holds image row r
  vec4 g = texelFetch(geom, p, 0);
  if (hasGeom == 1 && g.a <= 0.0) { outColor = vec4(0.0, 0.0, 0.0, 1.0); return; }
  vec3 L = Ldir, att = vec3(1.0);
  if (lightType != 0) {
    vec3 v = S - g.xyz;
    float invd = inversesqrt(max(dot(v, v), 1e-24));
    L = v * invd;
    float f = falloff == 0 ? invd * invd : invd;
    if (lightType == 2) {
      float ang = acos(clamp(-dot(L, spotAxis), -1.0, 1.0));
      float prof = ang <= beam ? 1.0 : (cutoff - ang) * invWidth;
      f *= ang < cutoff ? prof : 0.0;
    }
    att = f * I;
  }
  vec3 c = vec3(0.0);
  if (kind == 4) c = neural(L, p);
  else if (lightType == 0) { for (int i = 0; i < K; ++i) c += texelFetch(params, ivec2(i, 4), 0).r * mapAt(p, i); }  // eq. 24
  else if (kind == 0) { for (int i = 0; i < K; ++i) c += lobe(L, i) * mapAt(p, i); }
  else if (kind == 3) c = ptmSum(L, p);
  else c = shSum(L, p);
  outColor = vec4(c * att, 1.0);
}`;

const DISPLAY = `#version 300 es
precision highp float; precision highp int; precision highp sampler2D;
uniform sampler2D img;
uniform float gain, zoom, canvasH;
uniform int display;  // 1: the maps reconstruct sRGB-encoded values (a file from relight/OpenLIME)
uniform vec2 offset;
uniform ivec2 imgSize, tileOrigin, tileSize;  // a tile of level l: its first pixel and size in level pixels (whole: 0, W×H)
uniform float lscale;                         // 2^l: full-resolution pixels per level pixel
out vec4 outColor;
void main() {
  vec2 ip = (vec2(gl_FragCoord.x, canvasH - gl_FragCoord.y) - offset) / zoom;  // image pixel, y down
  ivec2 q0 = ivec2(floor(ip));
  if (ip.x < 0.0 || ip.y < 0.0 || q0.x >= imgSize.x || q0.y >= imgSize.y) { outColor = vec4(0.106, 0.110, 0.122, 1.0); return; }
  ivec2 q = ivec2(floor(ip / lscale)) - tileOrigin;
  if (q.x < 0 || q.y < 0 || q.x >= tileSize.x || q.y >= tileSize.y) discard;
  vec3 t = texelFetch(img, q, 0).rgb;
  if (display == 1) {
    if (gain == 1.0) { outColor = vec4(clamp(t, 0.0, 1.0), 1.0); return; }
    t = mix(t / 12.92, pow((max(t, 0.0) + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), t));  // to linear, then exposure
  }
  vec3 x = clamp(t * gain, 0.0, 1.0);
  vec3 s = mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), x));
  outColor = vec4(s, 1.0);
}`;

// ---------------------------------------------------------------------------------------
const st = { type: "directional", dir: null, pos: null, target: null, cutoff: 25, beam: 18, intensity: [1, 1, 1], falloff: "inverse_square",
             exposure: 0, ui: true, height: 1.5 };
let meta, gl, canvas, progRelight, progDisplay, fbo, linTex, paramsTex, mlpBuf, Klm, W, H, dirty = true, view = { zoom: 1, ox: 0, oy: 0 };
let tiled = false, lightGen = 0;
const frameTimes = [];
const sync = new Uint8Array(4);

function fail(msg) {
  document.title = "error: " + msg;
  const e = $("error");
  if (e) e.textContent = msg;
  throw new Error(msg);
}

function compile(type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) fail("shader: " + gl.getShaderInfoLog(s));
  return s;
}

function program(fs) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl.VERTEX_SHADER, VERT));
  gl.attachShader(p, compile(gl.FRAGMENT_SHADER, fs));
  gl.bindAttribLocation(p, 0, "pos");
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) fail("link: " + gl.getProgramInfoLog(p));
  p.u = (name) => gl.getUniformLocation(p, name);
  return p;
}

// vector helpers
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const add = (a, b, s = 1) => [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]];
const scl = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const norm = (a) => { const n = Math.hypot(...a); return n > 0 ? scl(a, 1 / n) : a; };
const frame = () => meta.basis.frame;  // pole, azimuth_axis, b

function fromLocal(u, v, w) { const f = frame(); return add(add(scl(f.azimuth_axis, u), f.b, v), f.pole, w); }
function toLocal(d) { const f = frame(); return [dot(d, f.azimuth_axis), dot(d, f.b), dot(d, f.pole)]; }

// ---------------------------------------------------------------------------------------
// URL state (DESIGN §4): #light=directional:X,Y,Z | point:X,Y,Z | spot:P:T:CUTOFF:BEAM, &intensity, &falloff, &exposure, &ui
function nums(s, n) {
  const v = String(s).split(",").map(Number);
  if (v.length !== n || v.some((x) => !Number.isFinite(x))) throw new Error(`expected ${n} numbers, got '${s}'`);
  return v;
}

function applyHash(hash) {
  const q = new URLSearchParams(String(hash || "").replace(/^#/, ""));
  const light = q.get("light");
  if (light) {
    const [type, ...rest] = light.split(":");
    if (type === "directional") { st.type = type; st.dir = norm(nums(rest[0], 3)); }
    else if (type === "point") { st.type = type; st.pos = nums(rest[0], 3); }
    else if (type === "spot") {
      st.type = type; st.pos = nums(rest[0], 3); st.target = nums(rest[1], 3);
      st.cutoff = Number(rest[2] ?? 25); st.beam = Number(rest[3] ?? 0.75 * st.cutoff);
    } else throw new Error(`unknown light '${type}'`);
  }
  if (q.has("intensity")) { const v = String(q.get("intensity")).split(",").map(Number); st.intensity = v.length === 1 ? [v[0], v[0], v[0]] : v; }
  if (q.has("falloff")) st.falloff = q.get("falloff") === "inverse" ? "inverse" : "inverse_square";
  if (q.has("exposure")) st.exposure = Number(q.get("exposure")) || 0;
  if (q.has("ui")) st.ui = q.get("ui") !== "0";
  dirty = true;
}

const f4 = (v) => v.map((x) => +x.toFixed(4)).join(",");
function hashOf() {
  let light;
  if (st.type === "directional") light = `directional:${f4(st.dir)}`;
  else if (st.type === "point") light = `point:${f4(st.pos)}`;
  else light = `spot:${f4(st.pos)}:${f4(st.target)}:${st.cutoff}:${st.beam}`;
  const I = st.intensity.every((x) => x === st.intensity[0]) ? `${+st.intensity[0].toPrecision(5)}` : st.intensity.map((x) => +x.toPrecision(5)).join(",");
  let h = `#light=${light}`;
  if (st.type !== "directional") h += `&intensity=${I}&falloff=${st.falloff}`;
  if (st.exposure) h += `&exposure=${+st.exposure.toFixed(2)}`;
  if (!st.ui) h += "&ui=0";
  return h;
}
let hashTimer = null;
function writeHash() {
  clearTimeout(hashTimer);
  hashTimer = setTimeout(() => history.replaceState(null, "", hashOf()), 120);
}

// ---------------------------------------------------------------------------------------
async function fetchBytes(name) {
  const r = await fetch(name);
  if (!r.ok) fail(`${name}: HTTP ${r.status}`);
  return r.arrayBuffer();
}

async function load() {
  meta = await (await fetch("bundle.json")).json();
  if (meta.format !== "srbf-web" || !(meta.version === 1 || (meta.version === 2 && meta.tiles))) fail("not an srbf-web bundle of version 1 or 2");
  W = meta.width; H = meta.height; tiled = !!meta.tiles;
  canvas = $("canvas");
  gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true, premultipliedAlpha: false, alpha: false });
  if (!gl) fail("this browser has no WebGL2");
  if (!gl.getExtension("EXT_color_buffer_float")) fail("this browser cannot render to float framebuffers (EXT_color_buffer_float)");
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  gl.pixelStorei(gl.UNPACK_COLORSPACE_CONVERSION_WEBGL, gl.NONE);
  gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
  gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
  const k = meta.basis.k;
  if (!tiled) await loadWhole(k);
  else {
    if (typeof DecompressionStream === "undefined") fail("this browser cannot read tiles (no DecompressionStream)");
    dummyGeom = texture2D(gl.TEXTURE1, gl.RGBA32F, 1, 1, gl.RGBA, gl.FLOAT, new Float32Array([0, 0, 0, 1]));
  }
  await loadCommon(k);
}

async function loadWhole(k) {
  // maps
  const mapsTex = gl.createTexture();
  gl.activeTexture(gl.TEXTURE0);
  gl.bindTexture(gl.TEXTURE_2D_ARRAY, mapsTex);
  if (meta.maps.encoding === "f16") {
    const data = new Uint16Array(await fetchBytes(meta.maps.file));
    if (data.length !== k * W * H * 3) fail("maps.f16 has the wrong size");
    gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGB16F, W, H, k, 0, gl.RGB, gl.HALF_FLOAT, data);
  } else {
    gl.texStorage3D(gl.TEXTURE_2D_ARRAY, 1, gl.RGB8, W, H, k);
    const bitmaps = await Promise.all(meta.maps.files.map(async (n) =>
      createImageBitmap(new Blob([await fetchBytes(n)], { type: "image/png" }), { colorSpaceConversion: "none", premultiplyAlpha: "none" })));
    bitmaps.forEach((b, i) => gl.texSubImage3D(gl.TEXTURE_2D_ARRAY, 0, 0, 0, i, W, H, 1, gl.RGB, gl.UNSIGNED_BYTE, b));
  }
  for (const t of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D_ARRAY, t, gl.NEAREST);
  // geometry (positions and coverage)
  const geom = meta.geometry ? new Float32Array(await fetchBytes(meta.geometry.file)) : new Float32Array(W * H * 4).fill(1);
  texture2D(gl.TEXTURE1, gl.RGBA32F, W, H, gl.RGBA, gl.FLOAT, geom);
  // the linear framebuffer
  linTex = texture2D(gl.TEXTURE3, gl.RGBA32F, W, H, gl.RGBA, gl.FLOAT, null);
  fbo = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
  gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, linTex, 0);
  if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) fail("float framebuffer incomplete");
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
}

async function loadCommon(k) {
  // the neural decoder's weights: a 16 KiB uniform block (zeros for the other bases)
  const wpad = new Float32Array(4096);
  if (meta.basis.kind === "neural") wpad.set(new Float32Array(await fetchBytes(meta.basis.mlp)));
  mlpBuf = gl.createBuffer();
  gl.bindBuffer(gl.UNIFORM_BUFFER, mlpBuf);
  gl.bufferData(gl.UNIFORM_BUFFER, wpad, gl.STATIC_DRAW);
  // per-map parameters
  const P = new Float32Array(k * 5 * 4);
  const put = (row, i, v) => P.set(v, (row * k + i) * 4);
  if (meta.basis.kind === "srbf") meta.basis.centres.forEach((c, i) => put(0, i, c));
  if (meta.maps.encoding === "u8" && !tiled) for (let i = 0; i < k; ++i) { put(1, i, meta.maps.offset[i]); put(2, i, meta.maps.scale[i]); }
  if (meta.basis.kind === "sh" || meta.basis.kind === "hsh") {
    const lg = (n) => { let s = 0; for (let j = 2; j <= n; ++j) s += Math.log(j); return s; };  // log n!
    const area = meta.basis.kind === "hsh" ? 2 * Math.PI : 4 * Math.PI;  // HSH: orthonormal over the hemisphere
    for (let l = 0; l <= meta.basis.lmax; ++l)
      for (let m = 0; m <= l; ++m) put(3, l * l + l + m, [Math.sqrt((2 * l + 1) / area * Math.exp(lg(l - m) - lg(l + m))), 0, 0, 0]);
  }
  paramsTex = texture2D(gl.TEXTURE2, gl.RGBA32F, k, 5, gl.RGBA, gl.FLOAT, P);
  Klm = new Float64Array(k);
  for (let i = 0; i < k; ++i) Klm[i] = P[(3 * k + i) * 4];
  // a full-screen triangle pair
  gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, -1, 1, 1, -1, 1, 1]), gl.STATIC_DRAW);
  gl.enableVertexAttribArray(0);
  gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
  progRelight = program(RELIGHT);
  progDisplay = program(DISPLAY);
  staticUniforms();
}

function texture2D(unit, internal, w, h, format, type, data) {
  const t = gl.createTexture();
  gl.activeTexture(unit);
  gl.bindTexture(gl.TEXTURE_2D, t);
  gl.texImage2D(gl.TEXTURE_2D, 0, internal, w, h, 0, format, type, data);
  for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, p, gl.NEAREST);
  for (const p of [gl.TEXTURE_WRAP_S, gl.TEXTURE_WRAP_T]) gl.texParameteri(gl.TEXTURE_2D, p, gl.CLAMP_TO_EDGE);
  return t;
}

function staticUniforms() {
  const b = meta.basis, p = progRelight;
  gl.useProgram(p);
  gl.uniform1i(p.u("maps"), 0); gl.uniform1i(p.u("geom"), 1); gl.uniform1i(p.u("params"), 2);
  gl.uniform1i(p.u("K"), b.k);
  gl.uniform1i(p.u("kind"), { srbf: 0, sh: 1, hsh: 2, ptm: 3, neural: 4 }[b.kind]);
  const blk = gl.getUniformBlockIndex(p, "MLP");
  if (blk !== gl.INVALID_INDEX) { gl.uniformBlockBinding(p, blk, 0); gl.bindBufferBase(gl.UNIFORM_BUFFER, 0, mlpBuf); }
  if (b.kind === "neural") {
    gl.uniform1i(p.u("nLayers"), b.shapes.length);
    gl.uniform1iv(p.u("dims"), new Int32Array([b.shapes[0][0], ...b.shapes.map((s) => s[1]), ...new Array(8 - b.shapes.length).fill(0)]));
    gl.uniform1f(p.u("nscale"), b.scale);
  }
  gl.uniform1i(p.u("hasGeom"), meta.geometry ? 1 : 0);
  gl.uniform1i(p.u("u8"), meta.maps.encoding === "u8" && !tiled ? 1 : 0);  // tiles arrive as floats
  gl.uniform3fv(p.u("frameA"), b.frame.azimuth_axis); gl.uniform3fv(p.u("frameB"), b.frame.b); gl.uniform3fv(p.u("frameP"), b.frame.pole);
  if (b.kind === "srbf") {
    const c = new Float32Array(24);
    c.set(b.poly.coef);
    gl.uniform1fv(p.u("pcoef"), c);
    gl.uniform1i(p.u("pdeg"), b.poly.coef.length - 1);
    gl.uniform1i(p.u("ppow"), b.poly.power);
    gl.uniform1f(p.u("pscale"), b.poly.scale);
    gl.uniform1f(p.u("poff"), -1.0 - b.poly.c_min * b.poly.scale);
  } else { gl.uniform1i(p.u("lmax"), b.lmax || 0); gl.uniform1f(p.u("minCos"), b.min_cos || 0); }
  gl.useProgram(progDisplay);
  gl.uniform1i(progDisplay.u("display"), meta.values === "display" ? 1 : 0);
  gl.uniform1i(progDisplay.u("img"), 3);
  gl.uniform2i(progDisplay.u("imgSize"), W, H);
  gl.uniform2i(progDisplay.u("tileOrigin"), 0, 0); gl.uniform2i(progDisplay.u("tileSize"), W, H); gl.uniform1f(progDisplay.u("lscale"), 1);
}

// ---------------------------------------------------------------------------------------
function render() {
  const t0 = performance.now();
  dirty = false;  // (a tiled frame that waits for tiles asks for the next)
  lightUniforms();
  if (tiled) renderTiled();
  else {
    gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
    gl.viewport(0, 0, W, H);
    gl.drawArrays(gl.TRIANGLES, 0, 6);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    displayUniforms();
    gl.drawArrays(gl.TRIANGLES, 0, 6);
  }
  gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, sync);  // waits for the frame (gl.finish does not, in Chromium)
  return performance.now() - t0;
}

function displayUniforms() {
  gl.useProgram(progDisplay);
  gl.viewport(0, 0, canvas.width, canvas.height);
  gl.uniform1f(progDisplay.u("gain"), Math.pow(2, st.exposure));
  gl.uniform1f(progDisplay.u("zoom"), view.zoom);
  gl.uniform2f(progDisplay.u("offset"), view.ox, view.oy);
  gl.uniform1f(progDisplay.u("canvasH"), canvas.height);
}

let lastLight = "";
function lightUniforms() {  // this frame's light; a new light makes every relit tile stale
  const key = JSON.stringify([st.type, st.dir, st.pos, st.target, st.cutoff, st.beam, st.intensity, st.falloff]);
  if (key !== lastLight) { lastLight = key; lightGen++; }
  const p = progRelight;
  gl.useProgram(p);
  const types = { directional: 0, point: 1, spot: 2 };
  gl.uniform1i(p.u("lightType"), types[st.type]);
  gl.uniform1i(p.u("falloff"), st.falloff === "inverse" ? 1 : 0);
  gl.uniform3fv(p.u("Ldir"), norm(st.dir));
  if (st.type === "directional" && meta.basis.kind !== "neural") {  // the k basis values once per frame, in double precision (as srbf.relight)
    const g = basisValues(norm(st.dir)), row = new Float32Array(g.length * 4);
    g.forEach((v, i) => { row[4 * i] = v; });
    gl.activeTexture(gl.TEXTURE2);
    gl.bindTexture(gl.TEXTURE_2D, paramsTex);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 4, g.length, 1, gl.RGBA, gl.FLOAT, row);
  } else {
    const E = meta.irradiance;
    gl.uniform3fv(p.u("S"), st.pos);
    gl.uniform3fv(p.u("I"), [0, 1, 2].map((c) => st.intensity[c] / E[c]));
    if (st.type === "spot") {
      const cut = st.cutoff * Math.PI / 180, beam = st.beam * Math.PI / 180;
      gl.uniform3fv(p.u("spotAxis"), norm(add(st.target, st.pos, -1)));
      gl.uniform1f(p.u("cutoff"), cut); gl.uniform1f(p.u("beam"), beam);
      gl.uniform1f(p.u("invWidth"), 1 / Math.max(cut - beam, 1e-9));
    }
  }
}

function basisValues(L) {  // G_i(L): SRBF exp(-acos(L·C_i)²/2Δ²), or real SH as srbf.SHBasis
  const b = meta.basis;
  if (b.kind === "srbf") {
    const s2 = 2 * b.spread * b.spread;
    return b.centres.map((C) => { const a = Math.acos(Math.min(1, Math.max(-1, dot(L, C)))); return Math.exp(-a * a / s2); });
  }
  const l0 = toLocal(L);
  if (b.kind === "ptm") return [l0[0] * l0[0], l0[1] * l0[1], l0[0] * l0[1], l0[0], l0[1], 1];
  const zc = Math.min(1, Math.max(-1, l0[2])), z = b.kind === "hsh" ? 2 * Math.max(zc, b.min_cos || 0) - 1 : zc;  // HSH: cos θ' = 2 cos θ − 1
  const phi = Math.atan2(l0[1], l0[0]), s = Math.sqrt(Math.max(0, 1 - z * z));
  const out = new Array(b.k).fill(0);
  let pmm = 1;
  for (let m = 0; m <= b.lmax; ++m) {
    if (m > 0) pmm *= (2 * m - 1) * s;
    let prev = 0, plm = pmm;
    for (let l = m; l <= b.lmax; ++l) {
      if (l === m + 1) { prev = plm; plm = z * (2 * m + 1) * pmm; }
      else if (l > m + 1) { const nxt = ((2 * l - 1) * z * plm - (l + m - 1) * prev) / (l - m); prev = plm; plm = nxt; }
      const K = Klm[l * l + l + m];
      if (m === 0) out[l * l + l] = K * plm;
      else { out[l * l + l + m] = Math.SQRT2 * K * Math.cos(m * phi) * plm; out[l * l + l - m] = Math.SQRT2 * K * Math.sin(m * phi) * plm; }
    }
  }
  return out;
}

function readPixels() {
  if (tiled) throw new Error("a tiled bundle: read a tile with srbfViewer.tilePixels(level, x, y)");
  gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
  const rgba = new Float32Array(W * H * 4);
  gl.readPixels(0, 0, W, H, gl.RGBA, gl.FLOAT, rgba);
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  const rgb = new Float32Array(W * H * 3);
  for (let i = 0; i < W * H; ++i) { rgb[3 * i] = rgba[4 * i]; rgb[3 * i + 1] = rgba[4 * i + 1]; rgb[3 * i + 2] = rgba[4 * i + 2]; }
  return { width: W, height: H, data: rgb };  // linear RGB, image rows top first
}

function base64(b) {
  let s = "";
  for (let i = 0; i < b.length; i += 0x8000) s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
  return btoa(s);
}

function readPixelsBase64() {  // the same as little-endian float32 bytes in base64 (for tests driving the page)
  const b = new Uint8Array(readPixels().data.buffer);
  let s = "";
  for (let i = 0; i < b.length; i += 0x8000) s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
  return btoa(s);
}

function benchmark(frames = 60) {  // frames per second along a moving light (each frame waits for the GPU)
  const save = JSON.stringify(st);
  const c = meta.geometry && meta.geometry.centre ? meta.geometry.centre : [0, 0, 0], R = meta.geometry ? meta.geometry.radius || 1 : 1;
  render();
  const t0 = performance.now();
  for (let i = 0; i < frames; ++i) {
    const a = 2 * Math.PI * i / frames;
    if (st.type === "directional") st.dir = fromLocal(0.6 * Math.cos(a), 0.6 * Math.sin(a), 0.8);
    else st.pos = add(c, fromLocal(1.5 * R * Math.cos(a), 1.5 * R * Math.sin(a), 1.5 * R));
    render();
  }
  const fps = frames / ((performance.now() - t0) / 1000);
  Object.assign(st, JSON.parse(save));
  render();
  return fps;
}

// ---------------------------------------------------------------------------------------
// tiled bundles (version 2): the maps as a pyramid of tiles, fetched as the view needs them,
// coarse levels first (srbf/web/tiles.py: level l is the image at 1/2^l, tile t{l}_{x}_{y}.z)
const tiles = new Map();  // name → {name, lv, x, y, x0, y0, w, h, state, maps, geom, lin, fbo, lit, used, ready}
const queue = [];
const MAX_INFLIGHT = 6, MAX_TILES = 192;
let dummyGeom = null, inflight = 0, lastFrame = { level: 0, want: 0, ready: 0 };
const tileStats = { requested: [], bytes: 0, firstFrameMs: null, firstFrameBytes: null };

const tileName = (lv, x, y) => `t${lv}_${x}_${y}.z`;
const topLevel = () => meta.tiles.levels.length - 1;

function levelFor(zoom) {  // the finest level needed: one level pixel at most one screen pixel
  return Math.max(0, Math.min(topLevel(), Math.floor(Math.log2(1 / zoom) + 1e-6)));
}

function visibleTiles(lv) {  // [lv, x, y] of the tiles of level lv that the canvas shows
  const [w, h, cols, rows] = meta.tiles.levels[lv], T = meta.tiles.size, s = view.zoom * 2 ** lv;
  const x0 = Math.max(0, -view.ox / s), x1 = Math.min(w, (canvas.width - view.ox) / s);
  const y0 = Math.max(0, -view.oy / s), y1 = Math.min(h, (canvas.height - view.oy) / s);
  const out = [];
  for (let ty = Math.floor(y0 / T); ty < Math.min(rows, Math.ceil(y1 / T)); ++ty)
    for (let tx = Math.floor(x0 / T); tx < Math.min(cols, Math.ceil(x1 / T)); ++tx) out.push([lv, tx, ty]);
  return out;
}

function request(lv, x, y) {
  const name = tileName(lv, x, y);
  let t = tiles.get(name);
  if (!t) {
    const [w, h] = meta.tiles.levels[lv], T = meta.tiles.size;
    t = { name, lv, x, y, x0: x * T, y0: y * T, w: Math.min(T, w - x * T), h: Math.min(T, h - y * T), state: "queued", lit: -1 };
    t.ready = new Promise((ok, ko) => { t.ok = ok; t.ko = ko; });
    t.ready.catch(() => {});
    tiles.set(name, t);
    queue.push(t);
  }
  t.used = performance.now();
  return t;
}

function pump() {
  queue.sort((a, b) => b.lv - a.lv);  // coarse first
  while (inflight < MAX_INFLIGHT && queue.length) {
    const t = queue.shift();
    inflight++; t.state = "loading";
    loadTile(t).then(() => { t.state = "ready"; t.ok(t); dirty = true; },
      (e) => { t.state = "failed"; t.ko(e); $("error").textContent = String(e); })
      .finally(() => { inflight--; pump(); });
  }
}

async function loadTile(t) {
  const r = await fetch(t.name);
  if (!r.ok) throw new Error(`${t.name}: HTTP ${r.status}`);
  const z = await r.arrayBuffer();
  tileStats.bytes += z.byteLength; tileStats.requested.push(t.name);
  const buf = await new Response(new Blob([z]).stream().pipeThrough(new DecompressionStream("deflate"))).arrayBuffer();
  const k = meta.basis.k, n = k * t.w * t.h * 3;
  let off, maps;
  t.maps = gl.createTexture();
  gl.activeTexture(gl.TEXTURE0);
  gl.bindTexture(gl.TEXTURE_2D_ARRAY, t.maps);
  if (meta.maps.encoding === "f16") {
    off = 2 * n;
    if (buf.byteLength < off) throw new Error(`${t.name}: too short`);
    gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGB16F, t.w, t.h, k, 0, gl.RGB, gl.HALF_FLOAT, new Uint16Array(buf, 0, n));
  } else {  // offsets, scales (k × 3 float32), then k × h × w × 3 bytes: value = offset + scale · q/255
    off = 24 * k + n;
    if (buf.byteLength < off) throw new Error(`${t.name}: too short`);
    const lo = new Float32Array(buf, 0, 3 * k), sc = new Float32Array(buf, 12 * k, 3 * k), q = new Uint8Array(buf, 24 * k, n);
    maps = new Float32Array(n);
    const plane = t.w * t.h * 3;
    for (let i = 0; i < k; ++i)
      for (let j = i * plane, e = j + plane; j < e; j += 3)
        for (let c = 0; c < 3; ++c) maps[j + c] = lo[3 * i + c] + sc[3 * i + c] * (q[j + c] / 255);
    gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGB16F, t.w, t.h, k, 0, gl.RGB, gl.FLOAT, maps);
  }
  for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D_ARRAY, p, gl.NEAREST);
  if (meta.tiles.geometry) {
    if (buf.byteLength !== off + 16 * t.w * t.h) throw new Error(`${t.name}: wrong size`);
    t.geom = texture2D(gl.TEXTURE1, gl.RGBA32F, t.w, t.h, gl.RGBA, gl.FLOAT, new Float32Array(buf.slice(off)));
  } else if (buf.byteLength !== off) throw new Error(`${t.name}: wrong size`);
  t.lin = texture2D(gl.TEXTURE3, gl.RGBA32F, t.w, t.h, gl.RGBA, gl.FLOAT, null);
  t.fbo = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, t.fbo);
  gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, t.lin, 0);
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
}

async function firstTiles() {  // the coarsest level's tiles in view: the first frame
  layout();
  const top = visibleTiles(topLevel()).map(([l, x, y]) => request(l, x, y));
  pump();
  await Promise.all(top.map((t) => t.ready));
}

function relightTile(t) {
  gl.useProgram(progRelight);
  gl.activeTexture(gl.TEXTURE0); gl.bindTexture(gl.TEXTURE_2D_ARRAY, t.maps);
  gl.activeTexture(gl.TEXTURE1); gl.bindTexture(gl.TEXTURE_2D, t.geom || dummyGeom);
  gl.bindFramebuffer(gl.FRAMEBUFFER, t.fbo);
  gl.viewport(0, 0, t.w, t.h);
  gl.drawArrays(gl.TRIANGLES, 0, 6);
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  t.lit = lightGen;
}

function renderTiled() {
  const lv = levelFor(view.zoom), want = visibleTiles(lv).map(([l, x, y]) => request(l, x, y));
  const wanted = new Set(want.map((t) => t.name));
  for (let i = queue.length - 1; i >= 0; --i)  // tiles asked for earlier and out of view now: not fetched
    if (!wanted.has(queue[i].name) && queue[i].lv !== topLevel()) { tiles.delete(queue[i].name); queue.splice(i, 1); }
  const ready = want.filter((t) => t.state === "ready"), draw = [];
  if (ready.length < want.length)  // coarser levels under the missing ones, coarsest first
    for (let l = topLevel(); l > lv; --l)
      for (const [a, b, c] of visibleTiles(l)) { const t = tiles.get(tileName(a, b, c)); if (t && t.state === "ready") { t.used = performance.now(); draw.push(t); } }
  draw.push(...ready);
  pump();
  for (const t of draw) if (t.lit !== lightGen) relightTile(t);
  displayUniforms();
  gl.clearColor(0.106, 0.110, 0.122, 1); gl.clear(gl.COLOR_BUFFER_BIT);
  gl.activeTexture(gl.TEXTURE3);
  gl.enable(gl.SCISSOR_TEST);
  for (const t of draw) {
    const f = 2 ** t.lv, s = view.zoom * f;
    const sx0 = Math.floor(view.ox + t.x0 * s), sx1 = Math.ceil(view.ox + (t.x0 + t.w) * s);
    const sy0 = Math.floor(view.oy + t.y0 * s), sy1 = Math.ceil(view.oy + (t.y0 + t.h) * s);
    gl.scissor(sx0, canvas.height - sy1, sx1 - sx0, sy1 - sy0);
    gl.bindTexture(gl.TEXTURE_2D, t.lin);
    gl.uniform2i(progDisplay.u("tileOrigin"), t.x0, t.y0); gl.uniform2i(progDisplay.u("tileSize"), t.w, t.h);
    gl.uniform1f(progDisplay.u("lscale"), f);
    gl.drawArrays(gl.TRIANGLES, 0, 6);
  }
  gl.disable(gl.SCISSOR_TEST);
  lastFrame = { level: lv, want: want.length, ready: ready.length };
  if (ready.length < want.length || inflight || queue.length) dirty = true;  // draw again as tiles arrive
  evict(new Set(draw.map((t) => t.name)));
}

function evict(keep) {  // at most MAX_TILES tiles held: the least recently used ones go (never the coarsest level)
  if (tiles.size <= MAX_TILES) return;
  const old = [...tiles.values()].filter((t) => t.state === "ready" && !keep.has(t.name) && t.lv !== topLevel()).sort((a, b) => a.used - b.used);
  for (const t of old.slice(0, tiles.size - MAX_TILES)) {
    for (const x of [t.maps, t.geom, t.lin]) if (x) gl.deleteTexture(x);
    gl.deleteFramebuffer(t.fbo);
    tiles.delete(t.name);
  }
}

async function tilePixels(lv, x, y) {  // a tile relit under the current light: linear RGB float32, base64 (tests)
  const t = request(lv, x, y);
  pump();
  await t.ready;
  lightUniforms();
  relightTile(t);
  gl.bindFramebuffer(gl.FRAMEBUFFER, t.fbo);
  const rgba = new Float32Array(t.w * t.h * 4), rgb = new Float32Array(t.w * t.h * 3);
  gl.readPixels(0, 0, t.w, t.h, gl.RGBA, gl.FLOAT, rgba);
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  for (let i = 0; i < t.w * t.h; ++i) { rgb[3 * i] = rgba[4 * i]; rgb[3 * i + 1] = rgba[4 * i + 1]; rgb[3 * i + 2] = rgba[4 * i + 2]; }
  return { width: t.w, height: t.h, data: base64(new Uint8Array(rgb.buffer)) };
}

// ---------------------------------------------------------------------------------------
// the controls
function sceneCentre() { return meta.geometry && meta.geometry.centre ? meta.geometry.centre : [0, 0, 0]; }
function sceneRadius() { return meta.geometry && meta.geometry.radius ? meta.geometry.radius : 1; }

function defaults() {
  st.dir = fromLocal(0.35, -0.25, Math.sqrt(1 - 0.35 * 0.35 - 0.25 * 0.25));
  const c = sceneCentre(), R = sceneRadius();
  st.pos = add(c, fromLocal(0.8 * R, -0.6 * R, 1.5 * R));
  st.target = c;
  const d2 = dot(add(st.pos, c, -1), add(st.pos, c, -1));
  st.intensity = [0, 1, 2].map((i) => meta.irradiance[i] * d2);  // the reference irradiance at the centre
}

function widgetUV(d) {  // a position or direction → the disc
  if (st.type === "directional") { const l = toLocal(norm(d)); return [l[0], l[1]]; }
  const l = toLocal(add(d, sceneCentre(), -1)), R = 2 * sceneRadius();
  return [l[0] / R, l[1] / R];
}

function drawWidget() {
  const w = $("widget"), c = w.getContext("2d"), r = w.width / 2;
  c.clearRect(0, 0, w.width, w.height);
  c.strokeStyle = "#444";
  for (const f of [1, 0.5]) { c.beginPath(); c.arc(r, r, r * f - 1, 0, 2 * Math.PI); c.stroke(); }
  c.fillStyle = "#567";
  for (const L of meta.lights) { const l = toLocal(L); if (l[2] >= 0) c.fillRect(r + l[0] * (r - 2) - 1, r - l[1] * (r - 2) - 1, 2, 2); }
  const [u, v] = widgetUV(st.type === "directional" ? st.dir : st.pos);
  c.fillStyle = "#fc4";
  c.beginPath(); c.arc(r + u * (r - 2), r - v * (r - 2), 6, 0, 2 * Math.PI); c.fill();
}

function fromWidget(u, v) {
  if (st.type === "directional") {
    const n = Math.hypot(u, v);
    if (n > 0.999) { u *= 0.999 / n; v *= 0.999 / n; }
    st.dir = fromLocal(u, v, Math.sqrt(Math.max(0, 1 - u * u - v * v)));
  } else {
    const R = 2 * sceneRadius(), h = dot(add(st.pos, sceneCentre(), -1), frame().pole);
    st.pos = add(sceneCentre(), fromLocal(u * R, v * R, h));
  }
  changed();
}

function syncControls() {
  $("type").value = st.type;
  $("falloff").value = st.falloff;
  $("exposure").value = st.exposure; $("expVal").textContent = st.exposure.toFixed(2);
  $("intensity").value = Math.log10(Math.max(st.intensity[0], 1e-6)); $("intVal").textContent = st.intensity.map((x) => +x.toPrecision(4)).join(", ");
  const h = st.pos ? dot(add(st.pos, sceneCentre(), -1), frame().pole) : 0;
  $("height").value = h / sceneRadius(); $("heightVal").textContent = h.toFixed(3);
  $("cutoff").value = st.cutoff; $("beam").value = st.beam;
  for (const id of ["heightRow", "intRow", "fallRow"]) $(id).style.display = st.type === "directional" ? "none" : "";
  $("spotRow").style.display = st.type === "spot" ? "" : "none";
  drawWidget();
}

function changed() { dirty = true; writeHash(); syncControls(); }

function layout() {
  document.body.classList.toggle("ui0", !st.ui);
  if (!st.ui && !tiled) { canvas.width = W; canvas.height = H; canvas.style.width = W + "px"; canvas.style.height = H + "px"; view = { zoom: 1, ox: 0, oy: 0 }; }
  else {
    const v = $("view"), cw = Math.max(1, st.ui ? v.clientWidth : window.innerWidth), ch = Math.max(1, st.ui ? v.clientHeight : window.innerHeight);
    canvas.width = cw; canvas.height = ch; canvas.style.width = cw + "px"; canvas.style.height = ch + "px";
    if (!view.user) fit();
  }
  dirty = true;
}

function fit() {
  const z = Math.min(canvas.width / W, canvas.height / H);
  view = { zoom: z, ox: (canvas.width - z * W) / 2, oy: (canvas.height - z * H) / 2 };
}

function bindControls() {
  $("type").onchange = (e) => { st.type = e.target.value; if (st.type !== "directional" && !st.pos) defaults(); changed(); };
  $("falloff").onchange = (e) => { st.falloff = e.target.value; changed(); };
  $("exposure").oninput = (e) => { st.exposure = Number(e.target.value); changed(); };
  $("intensity").oninput = (e) => { const v = Math.pow(10, Number(e.target.value)); st.intensity = [v, v, v]; changed(); };
  $("height").oninput = (e) => {
    const l = toLocal(add(st.pos, sceneCentre(), -1));
    st.pos = add(sceneCentre(), fromLocal(l[0], l[1], Number(e.target.value) * sceneRadius()));
    changed();
  };
  $("cutoff").onchange = (e) => { st.cutoff = Math.min(90, Math.max(1, Number(e.target.value))); st.beam = Math.min(st.beam, st.cutoff); changed(); };
  $("beam").onchange = (e) => { st.beam = Math.min(st.cutoff, Math.max(0.1, Number(e.target.value))); changed(); };
  const w = $("widget");
  const drag = (e) => {
    const r = w.getBoundingClientRect(), h = r.width / 2;
    fromWidget((e.clientX - r.left - h) / (h - 2), -(e.clientY - r.top - h) / (h - 2));
  };
  w.onpointerdown = (e) => { w.setPointerCapture(e.pointerId); drag(e); w.onpointermove = drag; };
  w.onpointerup = () => { w.onpointermove = null; };
  window.onkeydown = (e) => {
    const [u, v] = widgetUV(st.type === "directional" ? st.dir : st.pos), s = 0.03;
    const moves = { ArrowLeft: [-s, 0], ArrowRight: [s, 0], ArrowUp: [0, s], ArrowDown: [0, -s] };
    if (moves[e.key]) { fromWidget(u + moves[e.key][0], v + moves[e.key][1]); e.preventDefault(); }
    else if ((e.key === "PageUp" || e.key === "PageDown") && st.type !== "directional") {
      st.pos = add(st.pos, frame().pole, (e.key === "PageUp" ? 0.05 : -0.05) * sceneRadius()); changed(); e.preventDefault();
    }
  };
  // pan and zoom on the image
  canvas.onwheel = (e) => {
    if (!st.ui) return;
    e.preventDefault();
    const f = Math.exp(-e.deltaY * 0.0015), r = canvas.getBoundingClientRect(), x = e.clientX - r.left, y = e.clientY - r.top;
    view = { zoom: view.zoom * f, ox: x - (x - view.ox) * f, oy: y - (y - view.oy) * f, user: true };
    dirty = true;
  };
  canvas.onpointerdown = (e) => {
    if (!st.ui) return;
    canvas.setPointerCapture(e.pointerId);
    let lx = e.clientX, ly = e.clientY;
    canvas.onpointermove = (m) => { view.ox += m.clientX - lx; view.oy += m.clientY - ly; lx = m.clientX; ly = m.clientY; view.user = true; dirty = true; };
  };
  canvas.onpointerup = () => { canvas.onpointermove = null; };
  canvas.ondblclick = () => { view.user = false; fit(); dirty = true; };
  window.onresize = layout;
  window.onhashchange = () => { try { applyHash(location.hash); layout(); syncControls(); } catch (err) { $("error").textContent = String(err); } };
}

function drawFrame() {
  frameTimes.push(render());
  if (frameTimes.length > 30) frameTimes.shift();
  const ms = frameTimes.reduce((a, b) => a + b, 0) / frameTimes.length;
  $("fps").textContent = `${ms.toFixed(1)} ms per frame (${(1000 / ms).toFixed(1)} fps) over the last ${frameTimes.length}`;
}

function loop() {
  if (dirty) drawFrame();
  requestAnimationFrame(loop);
}

async function main() {
  try {
    await load();
    defaults();
    applyHash(location.hash);
    if (!st.dir) defaults();
    $("name").textContent = meta.title;
    $("status").textContent = `${W}×${H}, ${meta.basis.k} ${meta.basis.kind.toUpperCase()} maps (${meta.maps.encoding}` +
      (tiled ? `, ${meta.tiles.levels.length} levels of ${meta.tiles.size}-pixel tiles` : "") + `), ${meta.lights.length} sampled lights` +
      (meta.geometry && meta.geometry.centre ? "" : "; no positions: directional light only");
    if (!(meta.geometry && meta.geometry.centre)) for (const o of $("type").options) o.disabled = o.value !== "directional";
    bindControls();
    layout();
    syncControls();
    window.srbfViewer = {
      meta,
      setLight(spec) { applyHash(typeof spec === "string" ? spec : ""); if (typeof spec === "object") Object.assign(st, spec); layout(); syncControls(); return render(); },
      render, readPixels, readPixelsBase64, benchmark, state: st,
      setView(zoom, ox, oy) { view = { zoom, ox, oy, user: true }; dirty = true; drawFrame(); },
      tileStats: () => ({ ...tileStats, pending: inflight + queue.length, level: lastFrame.level, want: lastFrame.want, ready: lastFrame.ready }),
      tilePixels,
    };
    if (tiled) await firstTiles();
    drawFrame();
    tileStats.firstFrameMs = performance.now();
    tileStats.firstFrameBytes = tileStats.bytes;
    document.title = "ready";
    requestAnimationFrame(loop);
  } catch (err) {
    if (!String(document.title).startsWith("error")) document.title = "error: " + err.message;
    const e = $("error");
    if (e) e.textContent = String(err.stack || err);
  }
}

main();
