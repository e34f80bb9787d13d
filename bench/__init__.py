"""Benchmarks: print tables, are not tests. Run each as a module from the repository root,
`.venv/bin/python -m bench.NAME` (then bench/ never shadows a package or the standard library)."""
