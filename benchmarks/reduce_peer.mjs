// glTF-Transform side of benchmarks/reduce.py: build a glTF document from the arrays given on
// stdin (one node and one rotation/translation channel per track), then either run resample()
// on it and print the kept keys, write it to a file (for gltfpack), or read one back.
import { Document, NodeIO } from '@gltf-transform/core';
import { resample } from '@gltf-transform/functions';

const chunks = [];
for await (const chunk of process.stdin) chunks.push(chunk);
const job = JSON.parse(Buffer.concat(chunks).toString('utf8'));

function build(tracks) {
  const doc = new Document();
  const buffer = doc.createBuffer();
  const scene = doc.createScene();
  const anim = doc.createAnimation('clip');
  for (const t of tracks) {
    const node = doc.createNode(t.name);
    scene.addChild(node);
    const input = doc.createAccessor().setType('SCALAR').setArray(new Float32Array(t.times)).setBuffer(buffer);
    for (const [path, type, values] of [['rotation', 'VEC4', t.rotations], ['translation', 'VEC3', t.translations]]) {
      if (!values) continue;
      const output = doc.createAccessor().setType(type).setArray(new Float32Array(values)).setBuffer(buffer);
      const sampler = doc.createAnimationSampler().setInput(input).setOutput(output).setInterpolation('LINEAR');
      const channel = doc.createAnimationChannel().setTargetNode(node).setTargetPath(path).setSampler(sampler);
      anim.addSampler(sampler).addChannel(channel);
    }
  }
  return doc;
}

function dump(doc) {
  const out = [];
  for (const anim of doc.getRoot().listAnimations()) {
    for (const channel of anim.listChannels()) {
      const sampler = channel.getSampler();
      out.push({
        name: channel.getTargetNode().getName(), path: channel.getTargetPath(),
        interpolation: sampler.getInterpolation(),
        times: Array.from(sampler.getInput().getArray()),
        values: Array.from(sampler.getOutput().getArray()),
        normalized: sampler.getOutput().getNormalized(), componentType: sampler.getOutput().getComponentType(),
      });
    }
  }
  return out;
}

const io = new NodeIO();
if (job.mode === 'resample') {
  const doc = build(job.tracks);
  const start = process.hrtime.bigint();
  await doc.transform(resample({ tolerance: job.tolerance }));
  const seconds = Number(process.hrtime.bigint() - start) / 1e9;
  process.stdout.write(JSON.stringify({ seconds, channels: dump(doc) }));
} else if (job.mode === 'write') {
  await io.write(job.path, build(job.tracks));
  process.stdout.write('{}');
} else if (job.mode === 'read') {
  process.stdout.write(JSON.stringify({ channels: dump(await io.read(job.path)) }));
}
