// Validate glTF/GLB files with the Khronos glTF validator; prints one JSON report per file:
//   node tools/gltf-validator/validate.js FILE.glb [...]
// (the npm package has no command-line binary: validateBytes is its API, see PLATFORM.md)
const fs = require("fs");
const validator = require("gltf-validator");

(async () => {
  for (const path of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(path)));
    console.log(JSON.stringify({
      path,
      numErrors: report.issues.numErrors,
      numWarnings: report.issues.numWarnings,
      messages: report.issues.messages.filter((m) => m.severity <= 1).slice(0, 20),
      info: report.info,
    }));
  }
})().catch((e) => { console.error(String(e)); process.exit(2); });
