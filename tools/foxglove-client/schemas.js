// Foxglove's own JSON Schemas as npm's @foxglove/schemas ships them: the package has no .json files, its export
// `@foxglove/schemas/jsonschema` holds one object a schema (foxglove.NAME under NAME).
// Usage: node schemas.js NAME...               prints {"NAME": schema, ...} as one JSON line
//        node schemas.js --write DIR NAME...   writes DIR/NAME.json each (`make foxglove-schemas`: schemas/foxglove/)
// A name the package does not have is an error (exit 2).
"use strict";
const fs = require("fs");
const path = require("path");
const all = require("@foxglove/schemas/jsonschema");

let args = process.argv.slice(2);
let dir = null;
if (args[0] === "--write") {
  dir = args[1];
  args = args.slice(2);
}
const unknown = args.filter(n => !Object.prototype.hasOwnProperty.call(all, n));
if (!args.length || unknown.length) {
  console.error(unknown.length ? `not in @foxglove/schemas: ${unknown.join(", ")}` : "no schema named");
  process.exit(2);
}
if (dir === null) {
  process.stdout.write(JSON.stringify(Object.fromEntries(args.map(n => [n, all[n]]))) + "\n");
} else {
  for (const n of args) fs.writeFileSync(path.join(dir, `${n}.json`), JSON.stringify(all[n], null, 2) + "\n");
}
