#!/usr/bin/env bash
# A wheel a lab can install without a compiler (issue 19 item 8; `make wheel`).
#
#   scripts/build_wheel.sh [OUTDIR]        (default dist/)
#
# 1. Exports the committed tree (git archive HEAD: no build/, no copied _core .so, no uncommitted
#    edits) into a scratch folder and runs `pip wheel . --no-deps` there (build isolation: the
#    build requirements come from pyproject.toml, nothing from .venv).
# 2. `auditwheel show`s the wheel (auditwheel and patchelf in a scratch venv); a plain linux_*
#    tag is repaired to the manylinux tag auditwheel finds, and the script fails unless the wheel
#    it keeps has a manylinux tag.
# 3. Installs that wheel into a fresh venv whose PATH holds only python and basic tools (no gcc,
#    cc, c++, clang, make, cmake: checked), dependencies as binary wheels only (--only-binary
#    :all:, and constraints.txt where the tree has one), then runs `nanoscan reproduce --fast`
#    from outside the source tree and checks its metrics.json.
# Prints the wheel's tag, size and the time of each step; the wheel is copied to OUTDIR.
# KEEP_SCRATCH=1 keeps the scratch folder. Needs git, python3 (>= 3.11) with venv, network to PyPI.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
OUTDIR=${1:-$ROOT/dist}
PY=$(python3 -c 'import sys; print(sys.executable)')   # the real interpreter, not a pyenv shim
SCRATCH=$(mktemp -d /tmp/nanoscan-wheel.XXXXXX)
cleanup() { [ "${KEEP_SCRATCH:-0}" = 1 ] && echo "scratch kept: $SCRATCH" || rm -rf "$SCRATCH"; }
trap cleanup EXIT
# the fresh venv must see only itself: a PYTHONPATH of the caller (a source tree) would shadow the wheel
unset PYTHONPATH PYTHONHOME
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} PIP_DISABLE_PIP_VERSION_CHECK=1
now() { date +%s.%N; }
since() { python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$(now)"; }

# -- 1. a clean tree, then the wheel
t0=$(now)
mkdir -p "$SCRATCH/src" "$SCRATCH/dist" "$SCRATCH/wheelhouse"
git -C "$ROOT" archive --format=tar HEAD | tar -x -C "$SCRATCH/src"
commit=$(git -C "$ROOT" rev-parse --short HEAD)
if [ -n "$(git -C "$ROOT" status --porcelain --untracked-files=no)" ]; then
  echo "note: the working tree has uncommitted changes; the wheel is built from HEAD ($commit) only"
fi
"$PY" -m pip wheel --quiet --no-deps "$SCRATCH/src" -w "$SCRATCH/dist"
built=$(ls "$SCRATCH"/dist/nanoscan-*.whl)
t_build=$(since "$t0")
echo "built $(basename "$built") from $commit in ${t_build} s"

# -- 2. auditwheel (repair a plain linux_* wheel to its manylinux tag)
t0=$(now)
"$PY" -m venv "$SCRATCH/tools"
"$SCRATCH/tools/bin/pip" install --quiet "auditwheel>=6" "patchelf>=0.17"
export PATH="$SCRATCH/tools/bin:$PATH"
"$SCRATCH/tools/bin/auditwheel" show "$built" | tee "$SCRATCH/show.txt"
case "$(basename "$built")" in
  *manylinux*) wheel=$built ;;
  *) "$SCRATCH/tools/bin/auditwheel" repair "$built" -w "$SCRATCH/wheelhouse"
     wheel=$(ls "$SCRATCH"/wheelhouse/nanoscan-*.whl) ;;
esac
"$SCRATCH/tools/bin/auditwheel" show "$wheel" > "$SCRATCH/show-final.txt"
case "$(basename "$wheel")" in
  *manylinux*) ;;
  *) echo "error: $(basename "$wheel") has no manylinux tag" >&2; exit 1 ;;
esac
t_audit=$(since "$t0")

# -- 3. a fresh venv, no compiler on PATH: install and run
t0=$(now)
nocc="$SCRATCH/nocc-bin"
mkdir -p "$nocc"
for tool in sh bash env cat ls mkdir rm cp mv ln uname date tr sed grep head tail dirname basename readlink; do
  p=$(command -v "$tool" || true)
  [ -n "$p" ] && ln -sf "$p" "$nocc/$tool"
done
"$PY" -m venv "$SCRATCH/run"
runpath="$SCRATCH/run/bin:$nocc"
for cc in gcc cc c++ g++ clang make cmake ninja ld; do
  if PATH="$runpath" command -v "$cc" >/dev/null 2>&1; then
    echo "error: $cc is on the install PATH" >&2; exit 1
  fi
done
constraints=()
[ -f "$SCRATCH/src/constraints.txt" ] && constraints=(-c "$SCRATCH/src/constraints.txt")
PATH="$runpath" CC=/nonexistent/cc "$SCRATCH/run/bin/python" -m pip install --quiet --only-binary=:all: \
  "${constraints[@]}" "$wheel"
t_install=$(since "$t0")
t0=$(now)
cd "$SCRATCH"            # away from the source tree: the installed package is what runs
PATH="$runpath" "$SCRATCH/run/bin/nanoscan" reproduce --fast --quiet --out "$SCRATCH/repro" > "$SCRATCH/repro.log"
"$SCRATCH/run/bin/python" - "$SCRATCH/repro/metrics.json" <<'EOF'
import json, sys
m = json.load(open(sys.argv[1]))
assert m.get("fast") is True, "metrics.json: not a --fast run"
assert m["table1"], "metrics.json: no Table 1"
EOF
t_run=$(since "$t0")
loc=$("$SCRATCH/run/bin/python" -c 'import nanoscan._core as c; print(c.__file__)')
case "$loc" in "$SCRATCH/run/"*) ;; *) echo "error: _core imported from $loc, not the fresh venv" >&2; exit 1 ;; esac

mkdir -p "$OUTDIR"
cp "$wheel" "$OUTDIR/"
tag=$(grep -o 'manylinux_[0-9]*_[0-9]*_[a-z0-9_]*' "$SCRATCH/show-final.txt" | head -1)
size=$(du -k "$wheel" | cut -f1)
echo "wheel: $OUTDIR/$(basename "$wheel")"
echo "  tag ${tag:-?} (auditwheel show), ${size} KiB"
echo "  build ${t_build} s, auditwheel ${t_audit} s, install (fresh venv, no compiler on PATH) ${t_install} s," \
     "nanoscan reproduce --fast ${t_run} s"
