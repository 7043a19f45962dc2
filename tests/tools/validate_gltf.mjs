// Validates a glTF/GLB file with the Khronos validator; prints a JSON summary, exits 1 on errors.
// Usage: GLTF_VALIDATOR_DIR=<folder with node_modules/gltf-validator> node validate_gltf.mjs FILE
import fs from 'fs';
import { createRequire } from 'module';
const require = createRequire((process.env.GLTF_VALIDATOR_DIR || process.cwd()) + '/');
const validator = require('gltf-validator');
const data = new Uint8Array(fs.readFileSync(process.argv[2]));
const report = await validator.validateBytes(data);
const i = report.issues;
console.log(JSON.stringify({ errors: i.numErrors, warnings: i.numWarnings, infos: i.numInfos, messages: i.messages.slice(0, 8) }, null, 1));
process.exit(i.numErrors > 0 ? 1 : 0);
