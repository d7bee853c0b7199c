#!/usr/bin/env bash
# The wheels a GPU machine (torch + CUDA, no Warp) needs for the CUDA tests that use torch and rsl-rl alone, at this
# machine's installed versions, into .whl/ (git-ignored; about 1.3 MB): rsl-rl-lib, tensordict, pyvers, GitPython,
# gitdb, smmap. One device call then runs them, instead of the four that carry Warp, Newton and MuJoCo (.gpu/):
#   bash benchmarks/torch_wheels.sh
#   device: carry [".whl"], command:
#     python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl &&
#     PYTHONPATH=/tmp/site:$PWD ONLY_IMPORTABLE=1 bash benchmarks/gpu_cuda_tests.sh
set -euo pipefail
out=${1:-.whl}; py=${PYTHON:-python3}
pkgs=()
for name in rsl-rl-lib tensordict pyvers GitPython gitdb smmap; do
  v=$("$py" -c "import importlib.metadata as m, sys; print(m.version(sys.argv[1]))" "$name") \
    || { echo "torch_wheels.sh: $name is not installed here (pip install -e .[dev] first)" >&2; exit 1; }
  pkgs+=("$name==$v")
done
rm -rf "$out"; mkdir -p "$out"
"$py" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 -d "$out" "${pkgs[@]}" 2>&1 \
  | grep -v '^WARNING' || true
n=$(ls "$out"/*.whl 2>/dev/null | wc -l)
[ "$n" = ${#pkgs[@]} ] || { echo "torch_wheels.sh: got $n of ${#pkgs[@]} wheels in $out (${pkgs[*]})" >&2; exit 1; }
echo "torch_wheels.sh: ${pkgs[*]} -> $out ($(du -sh "$out" | cut -f1))"
