// Validates a .gltf with the Khronos glTF-Validator (npm gltf-validator, installed by
// .ci/validators) and prints its JSON report on stdout (tests/export.rs parses it).
//
// usage: node gltf_validate.mjs NPM_PREFIX FILE.gltf
import { readFile } from "node:fs/promises";
import { createRequire } from "node:module";
import path from "node:path";

const [, , prefix, file] = process.argv;
const require = createRequire(import.meta.url);
const validator = require(path.join(prefix, "node_modules", "gltf-validator"));
const dir = path.dirname(file);
const data = await readFile(file);
const report = await validator.validateBytes(new Uint8Array(data), {
  uri: path.basename(file),
  maxIssues: 0,
  externalResourceFunction: (uri) =>
    readFile(path.join(dir, decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
});
report.validatorVersion = validator.version();
console.log(JSON.stringify(report, null, 1));
