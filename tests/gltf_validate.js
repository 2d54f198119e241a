// Validate a .gltf/.glb with the Khronos glTF validator (npm package gltf-validator), external files
// (buffers, images) loaded from beside the asset. Usage: node gltf_validate.js NODE_MODULES_DIR FILE
// Prints the validator's JSON report on stdout; exit status 0 when a report was produced.
const fs = require("fs");
const path = require("path");
const validator = require(path.join(path.resolve(process.argv[2]), "gltf-validator"));
const file = path.resolve(process.argv[3]);
const loader = (uri) => new Promise((resolve, reject) => {
    fs.readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)), (err, data) =>
        err ? reject(err.toString()) : resolve(new Uint8Array(data)));
});
validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
    uri: path.basename(file), maxIssues: 0, writeTimestamp: false, externalResourceFunction: loader,
}).then((report) => {
    report.validatorVersion = validator.version();
    console.log(JSON.stringify(report, null, 1));
}).catch((error) => {
    console.error("validation failed: " + error);
    process.exit(1);
});
