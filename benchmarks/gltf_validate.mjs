// The Khronos glTF validator on one file: `node benchmarks/gltf_validate.mjs FILE.glb`, with
// the npm package `gltf-validator` installed where node finds it (NODE_PATH, or run from
// a folder with node_modules/gltf-validator). Prints the report's issue counts as JSON and
// exits 1 when it has errors.
import { createRequire } from "module";
import { readFileSync } from "fs";
import path from "path";

const require = createRequire(path.join(process.cwd(), "noop.js"));
const validator = require("gltf-validator");
const file = process.argv[2];
const report = await validator.validateBytes(new Uint8Array(readFileSync(file)));
const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
console.log(JSON.stringify({ file, numErrors, numWarnings, numInfos, numHints,
  messages: messages.map((m) => `${m.code} ${m.pointer || ""} ${m.message}`) }));
process.exit(numErrors > 0 ? 1 : 0);
