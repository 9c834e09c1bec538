#!/usr/bin/env bash
# The Python package end to end, as a user installs it: a fresh venv (git-ignored, under
# target/), maturin, the README's two commands (`maturin build --release`, then `pip install`
# of the wheel), the pytest suite in python/tests, and the example of docs/python.md run as
# written. Tests that need downloaded assets skip (naming the asset) where .assets is absent;
# run scripts/setup-assets.sh first to run them all.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
venv=target/ci-python-venv
start=$(date +%s)

rm -rf "$venv"
python3 -m venv "$venv"
# shellcheck disable=SC1091
. "$venv/bin/activate"
python -m pip install --quiet --upgrade pip
python -m pip install --quiet "maturin>=1.9.4,<2" numpy pytest matplotlib

rm -f target/wheels/madiff-*.whl
maturin build --release
pip install target/wheels/madiff-*.whl
built=$(date +%s)

python -m pytest -q python/tests

# docs/python.md's example: its first ```python block, run in an empty folder.
example=$(mktemp -d)
trap 'rm -rf "$example"' EXIT
python - "$repo/docs/python.md" "$example/example.py" <<'PY'
import re, sys
text = open(sys.argv[1]).read()
blocks = re.findall(r"```python\n(.*?)```", text, re.S)
if not blocks:
    sys.exit("docs/python.md has no ```python block")
open(sys.argv[2], "w").write(blocks[0])
PY
(cd "$example" && MPLBACKEND=Agg python example.py)
test -s "$example/forecast.png"
end=$(date +%s)
echo "ci-python: wheel built and installed in $((built - start)) s, tests and docs example in $((end - built)) s"
