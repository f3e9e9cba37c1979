// Evaluate every node animation channel of a glTF file with three.js, at given times.
// Usage: node three_sample.mjs FILE TIMES_JSON   (TIMES_JSON: {"<clip index>": [t0, t1, ...]})
// Prints {"clips": [{"index", "name", "channels": [{"node", "path", "interpolation", "values"}]}]},
// values (M, k) as evaluated by three.js's own interpolants (GLTFLoader's for CUBICSPLINE),
// quaternions in x, y, z, w order.
import fs from 'node:fs';
import path from 'node:path';

// three.js's loaders expect a browser global; imported after it is set.
globalThis.self ??= globalThis;
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, init = {}) { super(type); Object.assign(this, init); }
};
const { GLTFLoader } = await import('three/examples/jsm/loaders/GLTFLoader.js');

const [file, timesFile] = process.argv.slice(2);
const times = JSON.parse(fs.readFileSync(timesFile, 'utf8'));
const bytes = fs.readFileSync(file);
const data = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const PATHS = { quaternion: 'rotation', position: 'translation', scale: 'scale' };

const loader = new GLTFLoader();
// Buffers in external files are resolved relative to the asset, through a file:// fetch shim.
const nodeFetch = globalThis.fetch;
globalThis.fetch = async (url, options) => {
  if (!String(url).startsWith('file:')) return nodeFetch(url, options);
  return new Response(fs.readFileSync(decodeURIComponent(new URL(url).pathname)));
};
loader.parse(data, 'file://' + path.dirname(path.resolve(file)) + '/', (gltf) => {
  const nodeOf = new Map();
  for (const [object, association] of gltf.parser.associations) {
    if (association && association.nodes !== undefined && object.isObject3D) {
      nodeOf.set(object.name || object.uuid, association.nodes);
      nodeOf.set(object.uuid, association.nodes);
    }
  }
  const json = gltf.parser.json;
  const clips = [];
  gltf.animations.forEach((clip, index) => {
    const at = times[String(index)];
    if (!at) return;
    const channels = [];
    for (const track of clip.tracks) {
      const dot = track.name.lastIndexOf('.');
      const target = track.name.slice(0, dot);
      const property = track.name.slice(dot + 1);
      if (!(property in PATHS)) continue;
      const interpolant = track.createInterpolant();
      const values = at.map((t) => Array.from(interpolant.evaluate(t)));
      channels.push({ node: nodeOf.get(target) ?? null, target, path: PATHS[property], values,
                      interpolation: track.getInterpolation() });
    }
    clips.push({ index, name: json.animations[index].name ?? null, channels });
  });
  process.stdout.write(JSON.stringify({ clips }));
}, (error) => { console.error(String(error)); process.exit(3); });
