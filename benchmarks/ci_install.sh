#!/usr/bin/env bash
# The install phase of .ci/run, timed, with pip (session 19's steps) or with uv (.ci/install), in a
# new venv with caches off; then one import of everything the tests use. Alternate the two (A B A B):
#   bash benchmarks/ci_install.sh pip; bash benchmarks/ci_install.sh uv; bash benchmarks/ci_install.sh pip; ...
set -euo pipefail
how="${1:?usage: ci_install.sh pip|uv [VENV_DIR]}"
venv="${2:-$(mktemp -d)/venv}"
cd "$(dirname "$0")/.."
export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 UV_NO_CACHE=1
start=$(date +%s.%N)
python3 -m venv "$venv"
. "$venv/bin/activate"
case "$how" in
  pip)
    pip install -q --no-compile torch==2.13.0
    site="$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    python -m compileall -q -j 0 "$site/torch" > /dev/null &
    compile_pid=$!
    pip install -q --no-compile ".[dev,ray]" ./examples/plugin_nearest
    wait "$compile_pid" || true
    python -m compileall -q -j 0 "$site" > /dev/null || true ;;
  uv) bash .ci/install ;;
  *) echo "ci_install.sh: pip or uv, not '$how'" >&2; exit 2 ;;
esac
installed=$(date +%s.%N)
(cd /tmp && python -c "import torch, bullet_transfer, ray, pybullet, gymnasium, matplotlib, stable_baselines3, selenium, hypothesis, tensorboard, moviepy, jsonschema") 2>&1 | grep -v "build time" || true
done=$(date +%s.%N)
python - "$how" "$start" "$installed" "$done" <<'PY'
import sys
how, a, b, c = sys.argv[1], *map(float, sys.argv[2:])
print(f"{how}: install {b - a:.1f} s, import after it {c - b:.1f} s")
PY
