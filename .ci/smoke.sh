#!/usr/bin/env bash
# The wheel on its own: build the sdist and, from it, the wheel; install the wheel (and
# its dependencies, from the package index) into a fresh venv outside the checkout; run
# the command line there from another empty folder. A file that exists only in the
# checkout fails here. Usage: bash .ci/smoke.sh (from any folder; needs `build`).
set -euo pipefail
src="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
start=$SECONDS
passed=0
ok() { passed=$((passed + 1)); }  # after each step (set -e stops at a failing command)

echo "-- build the sdist and, from it, the wheel"
python -m build -q --outdir "$work/dist" "$src" >/dev/null
wheel="$(ls "$work"/dist/jaxshade-*.whl)"
sdist="$(ls "$work"/dist/jaxshade-*.tar.gz)"
python - "$wheel" "$sdist" "$src" <<'PY'
import os, sys, tarfile, zipfile

wheel, sdist, src = sys.argv[1:]
names = set(zipfile.ZipFile(wheel).namelist())
# Every file of jaxshade/, effects/ and fit/ (package data too), where the wheel maps it.
need = []
for folder, inside in (("jaxshade", "jaxshade"), ("effects", "jaxshade/effects"),
                       ("fit", "jaxshade/fit")):
    for root, dirs, files in os.walk(os.path.join(src, folder)):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        rel = os.path.relpath(root, os.path.join(src, folder))
        need += [os.path.normpath(os.path.join(inside, rel, f)) for f in files
                 if not f.endswith(".pyc")]
missing = [n for n in need if n not in names]
if not any(n.endswith((".dist-info/licenses/LICENSE", ".dist-info/LICENSE")) for n in names):
    missing.append("*.dist-info/licenses/LICENSE")
stray = sorted(n for n in names if n.startswith(("tests/", "benchmarks/", "effects/", "fit/")))
top = sdist.rsplit("/", 1)[1][: -len(".tar.gz")]
snames = set(tarfile.open(sdist).getnames())
missing += [f"sdist: {n}" for n in ("LICENSE", "CHANGELOG.md", "README.md", "pyproject.toml")
            if f"{top}/{n}" not in snames]
if missing or stray:
    sys.exit(f"wheel/sdist contents: missing {missing}, outside the package {stray}")
data = sorted(n for n in need if not n.endswith(".py"))
print(f"{wheel.rsplit('/', 1)[1]}: {len(names)} files, all {len(need)} of jaxshade/, effects/ "
      f"and fit/ (data: {', '.join(data)}); sdist: {len(snames)} files")
PY
ok

echo "-- install the wheel into a fresh venv outside the checkout"
python -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --upgrade pip
"$work/venv/bin/python" -m pip install -q "$wheel[meshes]"
mkdir "$work/run"
cd "$work/run"
export PATH="$work/venv/bin:$PATH" JAXSHADE_NO_CACHE=1
unset PYTHONPATH
python -c "import jaxshade, sys; f = jaxshade.__file__; print(f)
sys.exit(0 if f.startswith('$work/venv/') else 'jaxshade imported from outside the venv')"
ok
version="$(basename "$wheel" | cut -d- -f2)"
test "$(jaxshade --version)" = "jaxshade $version"
ok
echo "install: $((SECONDS - start)) s"

echo "-- jaxshade effects, render, animate, fit, a .glb mesh, demo"
jaxshade effects >effects.txt
grep -q "^cel-shading:" effects.txt
ok
jaxshade render cel-shading -o cel.png --mesh teapot --size 32x32
ok
jaxshade animate waves -o waves.gif --frames 3 --size 32x32
ok
jaxshade render wireframe -o target.png --mesh icosphere --size 32x32 --param "wire width=1.5"
# exit status 1 when the fit does not converge
jaxshade fit wireframe target.png --fit "wire width" --init "wire width=1.0" \
    --mesh icosphere --max-steps 20
ok
python -c "import trimesh; trimesh.creation.icosphere(subdivisions=2).export('ball.glb')"
jaxshade render cel-shading -o glb.png --mesh ball.glb --size 32x32
ok
t0=$SECONDS
jaxshade demo --out demo
ok
echo "demo: $((SECONDS - t0)) s"
# .ci/run builds the documentation site's gallery from this demo
if [ -n "${JAXSHADE_SMOKE_KEEP_DEMO:-}" ]; then cp -r demo "$JAXSHADE_SMOKE_KEEP_DEMO"; fi
python - <<'PY'
import os

import jaxshade as js
from jaxshade import effects

for f in ["cel.png", "target.png", "glb.png"] + [f"demo/{n}.png" for n in effects.names()]:
    assert js.load_image(f).shape[-1] == 4, f
assert os.path.getsize("waves.gif") > 0 and os.path.isfile("demo/index.html")
print(f"{len(effects.names())} effects in the demo; every file written")
PY
ok
echo "wheel stage: $((SECONDS - start)) s"
echo "smoke: $passed passed, 0 failed"
