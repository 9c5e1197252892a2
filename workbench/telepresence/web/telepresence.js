// Telepresence receiver: decodes the avatar package and the emotion stream of
// workbench/telepresence.py (same formats, see its docstring) and animates the face with three.js.
// Defines the global `Telepresence`; needs the global THREE (three.bundle.min.js).
(function (global) {
  'use strict';

  class CodecError extends Error {}

  // ---------------------------------------------------------------- bytes and bits
  function fromBase64(s) {
    const bin = atob(s);
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }
  function typed(Ctor, b64) { return new Ctor(fromBase64(b64).buffer); }

  const CRC32_TABLE = (() => {
    const t = new Uint32Array(256);
    for (let i = 0; i < 256; i++) {
      let c = i;
      for (let k = 0; k < 8; k++) c = c & 1 ? 0xEDB88320 ^ (c >>> 1) : c >>> 1;
      t[i] = c >>> 0;
    }
    return t;
  })();
  function crc32(bytes) {
    let c = 0xFFFFFFFF;
    for (let i = 0; i < bytes.length; i++) c = CRC32_TABLE[(c ^ bytes[i]) & 0xFF] ^ (c >>> 8);
    return (c ^ 0xFFFFFFFF) >>> 0;
  }
  const CRC8_TABLE = (() => {
    const t = new Uint8Array(256);
    for (let i = 0; i < 256; i++) {
      let c = i;
      for (let k = 0; k < 8; k++) c = c & 0x80 ? ((c << 1) ^ 0x07) & 0xFF : (c << 1) & 0xFF;
      t[i] = c;
    }
    return t;
  })();
  function crc8(bytes, n) {
    let c = 0;
    for (let i = 0; i < n; i++) c = CRC8_TABLE[c ^ bytes[i]];
    return c;
  }

  class BitReader {
    constructor(bytes, what) { this.b = bytes; this.pos = 0; this.what = what; }
    bit() {
      if (this.pos >= this.b.length * 8) throw new CodecError(`${this.what}: truncated at bit ${this.pos}`);
      const v = (this.b[this.pos >> 3] >> (7 - (this.pos & 7))) & 1;
      this.pos++;
      return v;
    }
    read(n) { let v = 0; for (let i = 0; i < n; i++) v = v * 2 + this.bit(); return v; }
    readUE(k) {
      let z = 0;
      while (this.bit() === 0) { if (++z > 40) throw new CodecError(`${this.what}: corrupt Exp-Golomb code`); }
      return (2 ** (z + k)) + this.read(z + k) - 2 ** k;
    }
    readSE(k) { const u = this.readUE(k); return u % 2 === 0 ? u / 2 : -(u + 1) / 2; }
  }

  // ---------------------------------------------------------------- avatar package
  function decodeAvatar(bytes, assets) {
    const what = 'avatar package';
    if (bytes.length < 8 || String.fromCharCode(...bytes.subarray(0, 4)) !== 'WBAV') {
      throw new CodecError(`${what}: does not start with WBAV (${bytes.length} bytes)`);
    }
    const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.length);
    const end = bytes.length - 4;
    let p = 4;
    const need = (n, field) => {
      if (p + n > end) throw new CodecError(`${what}: truncated at ${field} (needs ${p + n} bytes, got ${end})`);
    };
    need(2, 'version');
    const version = bytes[p], tidLen = bytes[p + 1]; p += 2;
    if (version !== 1) throw new CodecError(`${what}: format version ${version}, this receiver reads 1`);
    need(tidLen, 'template id');
    const tid = String.fromCharCode(...bytes.subarray(p, p + tidLen)); p += tidLen;
    need(19, 'header');
    const tver = dv.getUint32(p, true), rver = dv.getUint32(p + 4, true), n = dv.getUint16(p + 8, true);
    const q = dv.getFloat32(p + 10, true), scale = dv.getFloat32(p + 14, true), k = bytes[p + 18]; p += 19;
    need(4, 'vertex section length');
    const vlen = dv.getUint32(p, true); p += 4;
    need(vlen, 'vertex residuals');
    const vbytes = bytes.subarray(p, p + vlen); p += vlen;
    need(9, 'texture header');
    const fmt = bytes[p], w = dv.getUint16(p + 1, true), h = dv.getUint16(p + 3, true), tlen = dv.getUint32(p + 5, true);
    p += 9;
    need(tlen, 'texture');
    const tex = bytes.subarray(p, p + tlen); p += tlen;
    if (p !== end) throw new CodecError(`${what}: ${end - p} unexpected bytes before the checksum`);
    const crc = crc32(bytes.subarray(0, end)), stored = dv.getUint32(end, true);
    if (crc !== stored) throw new CodecError(`${what}: checksum mismatch: corrupt`);
    if (tid !== assets.template_id || tver !== assets.template_version) {
      throw new CodecError(`${what}: made for template ${tid} version ${tver.toString(16)}; this receiver has ` +
                           `${assets.template_id} version ${assets.template_version.toString(16)}`);
    }
    if (rver !== assets.rule_version) throw new CodecError(`${what}: emotion rule version ${rver.toString(16)} differs`);
    if (n !== assets.n_vertices) throw new CodecError(`${what}: ${n} vertices, template has ${assets.n_vertices}`);
    const mime = {1: 'image/jpeg', 2: 'image/webp'}[fmt];
    if (!mime) throw new CodecError(`${what}: unknown texture format code ${fmt}`);
    const br = new BitReader(vbytes, `${what} vertex residuals`);
    const T = assets._template, verts = new Float64Array(3 * n);
    for (let i = 0; i < 3 * n; i++) verts[i] = scale * T[i] + q * br.readSE(k);
    return {templateId: tid, vertices: verts, textureMime: mime, textureBytes: tex, width: w, height: h,
            bytes: bytes.length, crc: stored};
  }

  // ---------------------------------------------------------------- emotion stream
  function decodeStreamHeader(bytes) {
    const what = 'stream header';
    if (bytes.length < 20) throw new CodecError(`${what}: truncated (${bytes.length} bytes, needs 20)`);
    if (String.fromCharCode(...bytes.subarray(0, 4)) !== 'WBES') throw new CodecError(`${what}: no WBES magic`);
    const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.length);
    if (crc32(bytes.subarray(0, 16)) !== dv.getUint32(16, true)) throw new CodecError(`${what}: checksum mismatch`);
    const cfg = {version: bytes[4], fps: bytes[5], keyframeInterval: dv.getUint16(6, true), weightBits: bytes[8],
                 pose: bytes[9] !== 0, poseStep: dv.getFloat32(10, true), predictor: bytes[14], channels: bytes[15]};
    if (cfg.version !== 1) throw new CodecError(`${what}: format version ${cfg.version}, this receiver reads 1`);
    return cfg;
  }

  class StreamDecoder {
    constructor(cfg, nWeights) {
      this.cfg = cfg; this.nw = nWeights; this.history = []; this.lastSeq = null;
      this.shown = 0; this.droppedCorrupt = 0; this.skippedWaiting = 0; this.gaps = 0; this.lastError = '';
    }
    reset() { this.history = []; this.lastSeq = null; }
    predict() {
      const h = this.history, a = h[h.length - 1];
      if (this.cfg.predictor === 2 && h.length >= 2) { const b = h[h.length - 2]; return a.map((x, i) => 2 * x - b[i]); }
      return a.slice();
    }
    feed(p) {
      const cfg = this.cfg, C = cfg.nChannels;
      const crcOk = p.length >= 2 && crc8(p, p.length - 1) === p[p.length - 1];
      if (!crcOk) {
        this.droppedCorrupt++; this.history = []; this.lastError = 'checksum mismatch';
        return null;
      }
      const key = (p[0] & 0x80) !== 0, seq = p[0] & 0x7F;
      if (this.history.length && this.lastSeq !== null && seq !== (this.lastSeq + 1) % 128 && !key) {
        this.gaps++; this.history = [];
      }
      if (!key && !this.history.length) { this.skippedWaiting++; this.lastSeq = seq; return null; }
      let v;
      try {
        const br = new BitReader(p.subarray(1, p.length - 1), `stream packet ${seq}`);
        if (key) {
          v = [];
          for (let i = 0; i < this.nw; i++) v.push(br.read(cfg.weightBits));
          for (let i = this.nw; i < C; i++) v.push(br.readSE(4));
        } else {
          v = this.predict();
          if (p.length > 2) for (let i = 0; i < C; i++) v[i] += br.readSE(0);
        }
        const top = 2 ** cfg.weightBits - 1;
        for (let i = 0; i < this.nw; i++) {
          if (v[i] < 0 || v[i] > top) throw new CodecError(`stream packet ${seq}: weight out of range`);
        }
      } catch (e) {
        if (!(e instanceof CodecError)) throw e;
        this.droppedCorrupt++; this.history = []; this.lastError = e.message;
        return null;
      }
      this.history = (key ? [] : this.history).concat([v]).slice(-2);
      this.lastSeq = seq; this.shown++;
      return {seq, key, values: v};
    }
  }

  function unpackStream(bytes) {
    const cfg = decodeStreamHeader(bytes.subarray(0, 20));
    const packets = [];
    let p = 20;
    while (p < bytes.length) {
      const n = bytes[p];
      if (p + 1 + n > bytes.length) throw new CodecError(`stream file: packet ${packets.length} truncated`);
      packets.push(bytes.subarray(p + 1, p + 1 + n)); p += 1 + n;
    }
    return {cfg, packets};
  }

  // ---------------------------------------------------------------- the emotion rule
  class FaceModel {
    constructor(assets) {
      this.a = assets; this.n = assets.n_vertices; this.R = assets.n_regions;
      this.labels = typed(Uint8Array, assets.labels);
      this.W = typed(Float32Array, assets.memberships);
      this.P = typed(Float32Array, assets.ratios);
      this.neutral = null; this.E = null;
    }
    setNeutral(verts) {   // E(u) = W @ region extents(u), as affect.local_dimensions
      const n = this.n, R = this.R, lo = new Float64Array(3 * R).fill(Infinity), hi = new Float64Array(3 * R).fill(-Infinity);
      for (let i = 0; i < n; i++) {
        const r = this.labels[i];
        for (let a = 0; a < 3; a++) { const x = verts[3 * i + a]; lo[3 * r + a] = Math.min(lo[3 * r + a], x); hi[3 * r + a] = Math.max(hi[3 * r + a], x); }
      }
      const ext = new Float64Array(3 * R);
      for (let j = 0; j < 3 * R; j++) ext[j] = Number.isFinite(lo[j]) ? Math.max(hi[j] - lo[j], 1e-6) : 1.0;
      this.E = new Float64Array(3 * n);
      for (let i = 0; i < n; i++) {
        for (let r = 0; r < R; r++) {
          const w = this.W[i * R + r];
          if (w) for (let a = 0; a < 3; a++) this.E[3 * i + a] += w * ext[3 * r + a];
        }
      }
      this.neutral = verts;
    }
    animate(weights, out) {  // out[3n] = u + sum_e w_e P_e * E(u)
      const n3 = 3 * this.n;
      for (let j = 0; j < n3; j++) out[j] = this.neutral[j];
      for (let e = 0; e < weights.length; e++) {
        const w = weights[e];
        if (!w) continue;
        const off = e * n3;
        for (let j = 0; j < n3; j++) out[j] += w * this.P[off + j] * this.E[j];
      }
      return out;
    }
  }

  // ---------------------------------------------------------------- the displayed avatar
  // workbench/affect/avatar.py's DisplayModel / DisplayState, from the same tables (assets.display):
  // refined face = S (base + closure); interior = anchor @ face + size * offsets, moving with its
  // anchor (follow) and the jaw (linearised rigid fit to the jaw handles); folds blended by weight.
  function csr(a) {
    return {rows: a.rows, cols: a.cols, indptr: typed(Uint32Array, a.indptr), indices: typed(Uint16Array, a.indices),
            data: typed(Float64Array, a.data)};
  }
  function csrApply(M, x, out) {   // out (rows x 3) = M @ x (cols x 3)
    for (let r = 0; r < M.rows; r++) {
      let a = 0, b = 0, c = 0;
      for (let k = M.indptr[r]; k < M.indptr[r + 1]; k++) {
        const j = 3 * M.indices[k], w = M.data[k];
        a += w * x[j]; b += w * x[j + 1]; c += w * x[j + 2];
      }
      out[3 * r] = a; out[3 * r + 1] = b; out[3 * r + 2] = c;
    }
    return out;
  }
  function solve(A, b) {           // Gaussian elimination with partial pivoting, A (n x n) row-major
    const n = b.length, M = A.map((row, i) => row.concat([b[i]]));
    for (let c = 0; c < n; c++) {
      let p = c;
      for (let r = c + 1; r < n; r++) if (Math.abs(M[r][c]) > Math.abs(M[p][c])) p = r;
      [M[c], M[p]] = [M[p], M[c]];
      for (let r = c + 1; r < n; r++) {
        const f = M[r][c] / M[c][c];
        for (let k = c; k <= n; k++) M[r][k] -= f * M[c][k];
      }
    }
    const x = new Array(n).fill(0);
    for (let r = n - 1; r >= 0; r--) {
      let s = M[r][n];
      for (let k = r + 1; k < n; k++) s -= M[r][k] * x[k];
      x[r] = s / M[r][r];
    }
    return x;
  }
  function jawMotion(h0, d) {      // (t, w, c) with d(p) = t + w x (p - c), least squares (avatar.jaw_motion)
    const K = h0.length / 3, c = [0, 0, 0];
    for (let k = 0; k < K; k++) for (let a = 0; a < 3; a++) c[a] += h0[3 * k + a] / K;
    const AtA = Array.from({length: 6}, () => new Array(6).fill(0)), Atb = new Array(6).fill(0);
    for (let k = 0; k < K; k++) {
      const x = h0[3 * k] - c[0], y = h0[3 * k + 1] - c[1], z = h0[3 * k + 2] - c[2];
      const rows = [[1, 0, 0, 0, z, -y], [0, 1, 0, -z, 0, x], [0, 0, 1, y, -x, 0]];   // d = t + w x r
      for (let i = 0; i < 3; i++) {
        const r = rows[i], di = d[3 * k + i];
        for (let p = 0; p < 6; p++) { Atb[p] += r[p] * di; for (let q = 0; q < 6; q++) AtA[p][q] += r[p] * r[q]; }
      }
    }
    const s = solve(AtA, Atb);
    return {t: s.slice(0, 3), w: s.slice(3), c};
  }

  class DisplayModel {
    constructor(d, template) {
      this.d = d; this.T = template;
      this.S = csr(d.S); this.anchor = csr(d.anchor);
      this.nf = d.n_face; this.N = d.n_vertices; this.ni = this.N - this.nf;
      this.pairs = typed(Uint16Array, d.closure_pairs); this.spread = typed(Float64Array, d.closure_spread);
      this.offsets = typed(Float64Array, d.offsets); this.follow = typed(Float64Array, d.follow);
      this.jaw = typed(Float64Array, d.jaw); this.handles = typed(Uint16Array, d.jaw_handles);
      this.foldIndex = typed(Uint16Array, d.fold_index); this.folds = typed(Float64Array, d.folds);
      this.q = this.foldIndex.length;
      this.tmp = null; this.face = new Float64Array(3 * this.nf); this.dface = new Float64Array(3 * this.nf);
      this.aint = new Float64Array(3 * this.ni);
    }
    setNeutral(base) {
      const n3 = base.length, T = this.T;
      let num = 0, den = 0;
      for (let j = 0; j < n3; j++) { num += base[j] * T[j]; den += T[j] * T[j]; }
      this.size = Math.fround(num / den);                 // float32, as the avatar package's scale
      const clos = new Float64Array(n3), P = this.pairs.length / 2, half = new Float64Array(3 * P);
      for (let k = 0; k < P; k++) {
        const u = this.pairs[2 * k], l = this.pairs[2 * k + 1];
        const dx = base[3 * l] - base[3 * u], dy = base[3 * l + 1] - base[3 * u + 1], dz = base[3 * l + 2] - base[3 * u + 2];
        const press = this.d.lip_press_mm / Math.max(Math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9);   // avatar._closing_move
        const dd = [dx, dy, dz];
        for (let a = 0; a < 3; a++) {
          const h = 0.5 * dd[a] + press * dd[a];
          half[3 * k + a] = h; clos[3 * u + a] += h; clos[3 * l + a] -= h;
        }
      }
      for (let k = 0; k < this.d.n_spread; k++) {
        const b = this.spread[4 * k], row = this.spread[4 * k + 1], w = this.spread[4 * k + 2], sg = this.spread[4 * k + 3];
        for (let a = 0; a < 3; a++) clos[3 * b + a] += sg * w * half[3 * row + a];
      }
      this.closure = clos;
      this.base0 = Float64Array.from(base);
      this.tmp = new Float64Array(n3);
      for (let j = 0; j < n3; j++) this.tmp[j] = base[j] + clos[j];
      this.neutral = new Float64Array(3 * this.N);
      const face0 = csrApply(this.S, this.tmp, new Float64Array(3 * this.nf));
      this.neutral.set(face0);
      const int0 = csrApply(this.anchor, face0, new Float64Array(3 * this.ni));
      for (let j = 0; j < 3 * this.ni; j++) this.neutral[3 * this.nf + j] = int0[j] + this.size * this.offsets[j];
      const H = this.handles.length;
      this.h0 = new Float64Array(3 * H);
      for (let k = 0; k < H; k++) for (let a = 0; a < 3; a++) this.h0[3 * k + a] = base[3 * this.handles[k] + a];
    }
    frame(base, weights, out) {   // out (3N) display vertices of base (3n) with the folds of weights
      const n3 = base.length, nf3 = 3 * this.nf, q = this.q;
      for (let j = 0; j < n3; j++) this.tmp[j] = base[j] + this.closure[j];
      csrApply(this.S, this.tmp, this.face);
      for (let e = 0; e < weights.length; e++) {
        const w = weights[e];
        if (!w) continue;
        const off = 3 * q * e;
        for (let k = 0; k < q; k++) {
          const v = this.foldIndex[k];
          for (let a = 0; a < 3; a++) this.face[3 * v + a] += w * this.size * this.folds[off + 3 * k + a];
        }
      }
      for (let j = 0; j < nf3; j++) { out[j] = this.face[j]; this.dface[j] = this.face[j] - this.neutral[j]; }
      const H = this.handles.length, d = new Float64Array(3 * H);
      for (let k = 0; k < H; k++) for (let a = 0; a < 3; a++) d[3 * k + a] = base[3 * this.handles[k] + a] - this.h0[3 * k + a];
      const {t, w, c} = jawMotion(this.h0, d);
      csrApply(this.anchor, this.dface, this.aint);
      for (let i = 0; i < this.ni; i++) {
        const j = 3 * (this.nf + i), f = this.follow[i], g = this.jaw[i];
        const px = this.neutral[j] - c[0], py = this.neutral[j + 1] - c[1], pz = this.neutral[j + 2] - c[2];
        const jx = t[0] + w[1] * pz - w[2] * py, jy = t[1] + w[2] * px - w[0] * pz, jz = t[2] + w[0] * py - w[1] * px;
        out[j] = this.neutral[j] + f * this.aint[3 * i] + g * jx;
        out[j + 1] = this.neutral[j + 1] + f * this.aint[3 * i + 1] + g * jy;
        out[j + 2] = this.neutral[j + 2] + f * this.aint[3 * i + 2] + g * jz;
      }
      return out;
    }
  }

  function paintPalette(img, spec) {   // the texture with avatar.paint_palette's strip in its top rows
    const w = img.naturalWidth || img.width, h = img.naturalHeight || img.height;
    const cv = document.createElement('canvas');
    cv.width = w; cv.height = h;
    const g = cv.getContext('2d', {willReadFrequently: true});
    g.drawImage(img, 0, 0);
    const rows = Math.floor(spec.rows_fraction * h), K = spec.patches.length;
    const data = g.getImageData(0, 0, w, Math.max(rows, 1));
    for (let x = 0; x < w; x++) {
      const u = (x + 0.5) / w * K, k = Math.min(Math.floor(u), K - 1);
      const t = Math.min(1, Math.max(0, (u - k - spec.start) / spec.span));
      const [c0, c1] = spec.patches[k];
      for (let y = 0; y < rows; y++) {
        const o = 4 * (y * w + x);
        for (let a = 0; a < 3; a++) data.data[o + a] = Math.round((1 - t) * c0[a] + t * c1[a]);
        data.data[o + 3] = 255;
      }
    }
    if (rows > 0) g.putImageData(data, 0, 0);
    return cv;
  }

  function emoticonOf(weights, assets) {
    let best = 0;
    for (let e = 1; e < weights.length; e++) if (weights[e] > weights[best]) best = e;
    return weights[best] >= assets.emoticon_min_weight ? assets.emoticon_of[best] : 0;
  }
  const EMOJI = ['\u{1F610}', '\u{1F600}', '\u{1F61E}', '\u{1F62E}'];

  // ---------------------------------------------------------------- three.js view
  class View {
    constructor(canvas, assets) {
      const T = THREE;
      this.canvas = canvas; this.assets = assets;
      // shading on the texture's own (sRGB) values, no decode to linear light and no encode back:
      // the project's renderer's arithmetic (albedo x (ambient + key + fill)), whose shadows and folds
      // a linear workflow lifts by about 20 grey levels
      T.ColorManagement.enabled = false;
      this.renderer = new T.WebGLRenderer({canvas, antialias: true, preserveDrawingBuffer: true});
      this.renderer.outputColorSpace = T.LinearSRGBColorSpace;
      this.renderer.setClearColor(0xffffff, 1);
      this.scene = new T.Scene();
      // the portrait key + fill of the project's renderer (workbench/render/rendering.py,
      // PORTRAIT_LIGHTS), without its cast shadows: a key from the upper left (azimuth 30,
      // elevation 35 deg), a fill at about a third from the right near eye height, a low ambient,
      // so that brows, furrows and folds show as shading (three.js: y up, z toward the viewer)
      const deg = Math.PI / 180;
      this.scene.add(new T.AmbientLight(0xffffff, 0.14 * Math.PI));
      const key = new T.DirectionalLight(0xffffff, 0.72 * Math.PI);
      key.position.set(-Math.sin(30 * deg) * Math.cos(35 * deg), Math.sin(35 * deg), Math.cos(30 * deg) * Math.cos(35 * deg));
      this.scene.add(key);
      const fill = new T.DirectionalLight(0xffffff, 0.26 * Math.PI);
      fill.position.set(Math.sin(50 * deg) * Math.cos(10 * deg), Math.sin(10 * deg), Math.cos(50 * deg) * Math.cos(10 * deg));
      this.scene.add(fill);
      this.camera = new T.PerspectiveCamera(30, canvas.width / canvas.height, 10, 5000);
      const n = assets.n_vertices, disp = assets.display;
      this.display = disp ? new DisplayModel(disp, assets._template) : null;
      const N = disp ? disp.n_vertices : n;
      this.positions = new Float32Array(3 * N);
      this.work = new Float64Array(3 * n);
      this.shown = new Float64Array(3 * N);
      this.geometry = new T.BufferGeometry();
      this.geometry.setIndex(new T.BufferAttribute(typed(Uint16Array, disp ? disp.faces : assets.faces), 1));
      this.geometry.setAttribute('position', new T.BufferAttribute(this.positions, 3));
      this.geometry.setAttribute('uv', new T.BufferAttribute(typed(Float32Array, disp ? disp.uvs : assets.uvs), 2));
      this.material = new T.MeshLambertMaterial({color: 0xc8c2bd, side: T.DoubleSide});
      this.mesh = new T.Mesh(this.geometry, this.material);
      this.scene.add(this.mesh);
      this.model = new FaceModel(assets);
      this.painted = 0;
      this.small = document.createElement('canvas');
      this.small.width = 40; this.small.height = 44;
    }
    setAvatar(avatar) {   // geometry now; the texture decodes in the background (returns its promise)
      this.model.setNeutral(avatar.vertices);
      if (this.display) this.display.setNeutral(avatar.vertices);
      const v = avatar.vertices, n = this.assets.n_vertices, lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
      for (let i = 0; i < n; i++) for (let a = 0; a < 3; a++) { lo[a] = Math.min(lo[a], v[3 * i + a]); hi[a] = Math.max(hi[a], v[3 * i + a]); }
      const c = lo.map((x, a) => 0.5 * (x + hi[a]));
      const dist = 110 / Math.tan(15 * Math.PI / 180);    // 220 mm fill the height, as workbench.rendering
      this.camera.position.set(c[0], c[1], c[2] + dist);
      this.camera.lookAt(c[0], c[1], c[2]);
      this.setWeights(new Array(this.assets.emotions.length).fill(0), null);
      const img = new Image();
      const url = URL.createObjectURL(new Blob([avatar.textureBytes], {type: avatar.textureMime}));
      return new Promise((resolve, reject) => {
        img.onload = () => {
          URL.revokeObjectURL(url);
          const tex = new THREE.Texture(this.display ? paintPalette(img, this.assets.display.palette) : img);
          tex.flipY = false;                             // UV v runs down from the image top
          tex.colorSpace = THREE.NoColorSpace;          // see the renderer's colour space above
          tex.needsUpdate = true;
          if (this.material.map) this.material.map.dispose();
          this.material.map = tex;
          this.material.color.set(0xffffff);
          this.material.needsUpdate = true;
          resolve();
        };
        img.onerror = () => reject(new CodecError(`avatar package: the ${avatar.textureMime} texture does not decode`));
        img.src = url;
      });
    }
    setWeights(weights, poseDeg) {
      this.model.animate(weights, this.work);
      if (this.display) this.positions.set(this.display.frame(this.work, weights, this.shown));
      else this.positions.set(this.work);
      this.geometry.attributes.position.needsUpdate = true;
      this.geometry.computeVertexNormals();
      const d = Math.PI / 180;
      if (poseDeg) this.mesh.rotation.set(poseDeg[1] * d, poseDeg[0] * d, poseDeg[2] * d, 'YXZ');
      else this.mesh.rotation.set(0, 0, 0, 'YXZ');
      let s = 0;
      const shown = this.display ? this.shown : this.work;
      for (let j = 0; j < shown.length; j++) s += shown[j];
      this.vsum = s;
    }
    render() { this.renderer.render(this.scene, this.camera); this.painted++; }
    canvasStats() {   // (FNV-1a hash, non-white pixels) of a 40x44 copy of the canvas
      const g = this.small.getContext('2d', {willReadFrequently: true});
      g.drawImage(this.canvas, 0, 0, this.small.width, this.small.height);
      const px = g.getImageData(0, 0, this.small.width, this.small.height).data;
      let h = 0x811C9DC5, ink = 0;
      for (let i = 0; i < px.length; i += 4) {
        if (px[i] + px[i + 1] + px[i + 2] < 750) ink++;
        for (let k = 0; k < 3; k++) { h ^= px[i + k] >> 2; h = Math.imul(h, 0x01000193) >>> 0; }
      }
      const scale = (this.canvas.width * this.canvas.height) / (this.small.width * this.small.height);
      return {hash: h >>> 0, inkPx: Math.round(ink * scale)};
    }
  }

  // ---------------------------------------------------------------- player (live or offline)
  function start(config) {
    const assets = config.assets;
    assets._template = typed(Float64Array, assets.template_mm);
    const statusEl = document.getElementById('status'), emojiEl = document.getElementById('emoticon');
    const view = new View(document.getElementById('face'), assets);
    const nw = assets.emotions.length;
    const st = {state: 'starting', avatarBytes: 0, streamBytes: 0, t0: performance.now(), decoder: null, cfg: null,
                avatar: null, latest: null, rafPending: false, ws: null, connections: 0, error: ''};

    function showStatus() {
      const d = st.decoder, secs = (performance.now() - st.t0) / 1000;
      statusEl.textContent = [
        `mode        ${config.mode} (${st.state})`,
        `avatar      ${st.avatarBytes} bytes` + (st.avatar ? ` (${st.avatar.width}px ${st.avatar.textureMime})` : ''),
        `stream      ${st.streamBytes} bytes, ${(8 * st.streamBytes / 1000 / Math.max(secs, 1e-3)).toFixed(2)} kbit/s`,
        `frames      ${d ? d.shown : 0} shown, ${d ? d.skippedWaiting : 0} waited for a keyframe, ` +
          `${d ? d.droppedCorrupt : 0} corrupt dropped, ${d ? d.gaps : 0} gaps`,
        `painted     ${view.painted}` + (config.mode === 'live' ? `, connections ${st.connections}` : ''),
        st.error ? `error       ${st.error}` : '',
      ].join('\n');
    }

    function report(msg) { if (st.ws && st.ws.readyState === 1) st.ws.send(JSON.stringify(msg)); }

    function paint() {
      st.rafPending = false;
      const fr = st.latest;
      if (!fr || !st.avatar) return;
      const tPaint = performance.now();
      const w = fr.values.slice(0, nw).map((x) => x / (2 ** st.cfg.weightBits - 1));
      const pose = st.cfg.pose ? fr.values.slice(nw).map((x) => x * st.cfg.poseStep) : null;
      view.setWeights(w, pose);
      view.render();
      emojiEl.textContent = EMOJI[emoticonOf(w, assets)];
      // where a frame's time goes in the page: waiting for the next animation frame, then the paint
      report({t: 'painted', seq: fr.seq, values: fr.values, vsum: view.vsum, shown: st.decoder.shown,
              wait_ms: tPaint - fr.tArrive, paint_ms: performance.now() - tPaint});
      if (view.painted % 10 === 1) {
        const cs = view.canvasStats();
        report({t: 'canvas', hash: cs.hash, ink_px: cs.inkPx, painted: view.painted});
        console.log(`telepresence-viewer: ${st.decoder.shown} frames shown, ${cs.inkPx} px painted, hash ${cs.hash}, textured ${st.textured ? 1 : 0}`);
      }
      if (view.painted % 5 === 1) showStatus();
    }

    function onFrame(packet) {
      st.streamBytes += packet.length;
      const fr = st.decoder.feed(packet);
      if (fr) {
        fr.tArrive = performance.now();
        st.latest = fr;
        requestPaint();
        if (st.decoder.shown % 50 === 0) console.log(`telepresence-viewer: ${st.decoder.shown} frames shown`);
      }
    }

    function onAvatar(bytes) {
      st.avatarBytes = bytes.length;
      const av = decodeAvatar(bytes, assets);
      st.avatar = av;
      view.setAvatar(av).then(() => { st.textured = true; if (st.latest) requestPaint(); }).catch(fail);
    }

    function requestPaint() {
      if (!st.rafPending) { st.rafPending = true; requestAnimationFrame(paint); }
    }

    function fail(e) {
      st.error = e.message || String(e);
      console.warn('telepresence-viewer: ' + st.error);
      showStatus();
    }

    if (config.mode === 'offline') {
      const {cfg, packets} = unpackStream(fromBase64(config.stream));
      cfg.nChannels = nw + (cfg.pose ? 3 : 0);
      st.cfg = cfg; st.decoder = new StreamDecoder(cfg, nw); st.state = 'playing';
      try { onAvatar(fromBase64(config.avatar)); } catch (e) { fail(e); return; }
      let i = 0;
      setInterval(() => {
        if (i === packets.length) i = 0;
        onFrame(packets[i++]);
      }, 1000 / cfg.fps);
      showStatus();
      return;
    }

    let retry = 250;
    function connect() {
      const have = st.avatar ? `?have=${st.avatar.crc.toString(16).padStart(8, '0')}` : '';
      const ws = new WebSocket(`ws://${location.host}/ws${have}`);
      ws.binaryType = 'arraybuffer';
      st.ws = ws; st.state = 'connecting';
      let chain = Promise.resolve(), headerSeen = false;
      ws.onopen = () => { st.connections++; st.state = 'connected'; retry = 250; showStatus(); };
      ws.onmessage = (ev) => {
        const bytes = new Uint8Array(ev.data);
        if (!headerSeen) {                 // order on the wire: [avatar package], stream header, packets
          const magic = String.fromCharCode(...bytes.subarray(0, 4));
          if (magic === 'WBAV') { chain = chain.then(() => onAvatar(bytes)).catch(fail); return; }
          headerSeen = true;
          chain = chain.then(() => {
            const cfg = decodeStreamHeader(bytes);
            cfg.nChannels = nw + (cfg.pose ? 3 : 0);
            st.cfg = cfg;
            st.decoder = st.decoder ? Object.assign(st.decoder, {cfg}) : new StreamDecoder(cfg, nw);
            st.decoder.reset();                       // a (re)joiner waits for the next keyframe
            st.state = 'live';
          }).catch(fail);
          return;
        }
        chain = chain.then(() => onFrame(bytes)).catch(fail);
      };
      ws.onclose = () => {
        st.state = `reconnecting in ${retry} ms`; showStatus();
        setTimeout(connect, retry);
        retry = Math.min(2 * retry, 4000);
      };
    }
    connect();
  }

  global.Telepresence = {start, decodeAvatar, decodeStreamHeader, unpackStream, StreamDecoder, FaceModel, DisplayModel,
                         CodecError,
                         crc32, crc8};
})(window);
