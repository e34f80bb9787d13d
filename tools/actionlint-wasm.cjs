// Runs actionlint's WebAssembly build (npm `actionlint`) on workflow files, one finding per line
// as the binary prints them; exit 1 when there is any. Usage: node actionlint-wasm.cjs PKG_DIR FILE...
const fs = require("node:fs");
const path = require("node:path");

async function main() {
  const [pkg, ...files] = process.argv.slice(2);
  const { createLinter } = require(path.resolve(pkg));
  const lint = await createLinter();
  let findings = 0;
  for (const file of files) {
    for (const r of lint(fs.readFileSync(file, "utf8"), file)) {
      console.log(`${file}:${r.line}:${r.column}: ${r.message} [${r.kind}]`);
      findings += 1;
    }
  }
  process.exit(findings ? 1 : 0);
}

main().catch((error) => {
  console.error(`actionlint-wasm: ${error.message}`);
  process.exit(3);
});
