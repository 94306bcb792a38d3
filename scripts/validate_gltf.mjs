// Runs the Khronos glTF-Validator (npm `gltf-validator`, pinned in package.json) on each file
// named on the command line and prints one line per file: errors, warnings, infos, hints, and
// every error and warning message. Exits 1 when any file has an error or a warning, 2 on a bad
// invocation. `tests/it/export.rs` runs it on the GLBs grasphoi exports.
//
//   node scripts/validate_gltf.mjs result.glb [more.glb …]
import { readFile } from "node:fs/promises";
import { basename } from "node:path";
import validator from "gltf-validator";

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node scripts/validate_gltf.mjs FILE.glb [FILE.glb …]");
  process.exit(2);
}
let failed = false;
for (const file of files) {
  const bytes = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(bytes, {
    uri: basename(file),
    maxIssues: 0,
    // A GLB holds everything; nothing outside it is ever read.
    externalResourceFunction: (uri) => Promise.reject(new Error(`external resource ${uri} is not read`)),
  });
  const i = report.issues;
  console.log(
    `${file}: ${i.numErrors} errors, ${i.numWarnings} warnings, ${i.numInfos} infos, ${i.numHints} hints`,
  );
  for (const m of i.messages) {
    // Severity: 0 error, 1 warning, 2 info, 3 hint.
    if (m.severity <= 1) {
      console.log(`  ${m.severity === 0 ? "error" : "warning"} ${m.code} at ${m.pointer ?? m.offset}: ${m.message}`);
    }
  }
  if (i.numErrors > 0 || i.numWarnings > 0) failed = true;
}
process.exit(failed ? 1 : 0);
