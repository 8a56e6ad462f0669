// Validates every message of a JSON-lines file ({"schema": "foxglove.NAME", "message": ...})
// against Foxglove's published JSON schemas (@foxglove/schemas) with Ajv; prints one JSON line:
// {"valid": N, "invalid": [...first errors...], "schemas": {...}}.
//
// node validate.js MESSAGES.jsonl   (NODE_PATH: a node_modules with @foxglove/schemas and ajv)
const fs = require("fs");
const readline = require("readline");
const Ajv = require("ajv");
const schemas = require("@foxglove/schemas/jsonschema");

const ajv = new Ajv({ strict: false, allErrors: true });
const validators = {};
let valid = 0;
const invalid = [];
const bySchema = {};
const lines = readline.createInterface({ input: fs.createReadStream(process.argv[2]) });
lines.on("line", (line) => {
  const { schema, message } = JSON.parse(line);
  const name = schema.replace(/^foxglove\./, "");
  if (!(name in schemas)) {
    invalid.push({ schema, error: "no such schema in @foxglove/schemas" });
    return;
  }
  validators[name] = validators[name] || ajv.compile(schemas[name]);
  bySchema[schema] = (bySchema[schema] || 0) + 1;
  if (validators[name](message)) {
    valid += 1;
  } else if (invalid.length < 5) {
    invalid.push({ schema, errors: validators[name].errors });
  } else {
    invalid.push({ schema });
  }
});
lines.on("close", () => {
  console.log(JSON.stringify({ valid, invalid, schemas: bySchema }));
});
