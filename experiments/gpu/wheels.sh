#!/usr/bin/env bash
# Here, not on the GPU machine: build .whl/ (git-ignored, ~34 MB), the wheels the device lacks beside its own
# JAX, at the versions of requirements.lock, for its Python 3.12. Nothing under runs/ or .whl/ outlives a
# session's checkout, so each session builds it once (seconds; after `make install`):  bash experiments/gpu/wheels.sh
# WHEELS=kinetix leaves out the MuJoCo testbed's and MCAP's wheels (mujoco, mujoco-mjx, glfw, trimesh, mcap:
# ~7.8 MB), which the Kinetix pipeline never imports, to make room in a carry for one level's checkpoints
# (experiments/results/kinetix/finishing.md, "How long a machine stays").
set -euo pipefail
cd "$(dirname "$0")/../.."
pip="${PIP:-.venv/bin/pip}"
pkgs="kinetix-env jax2d jaxgl gymnax gymnasium distrax tfp-nightly dm-tree decorator grain array_record zarr
numcodecs asciitree omegaconf wandb pydantic pydantic_core annotated-types typing-inspection opentelemetry-api
platformdirs portpicker"
case "${WHEELS:-all}" in
  all) pkgs="$pkgs mujoco mujoco-mjx glfw trimesh mcap" ;;
  kinetix) ;;
  *) echo "WHEELS=${WHEELS}: expected all or kinetix"; exit 1 ;;
esac
pins=()
for p in $pkgs; do
  pin=$(grep -i -E "^${p//[-_]/[-_]}==" requirements.lock) || { echo "$p is not in requirements.lock"; exit 1; }
  pins+=("$pin")
done
rm -rf .whl.tmp && mkdir .whl.tmp
"$pip" download -q --no-deps --only-binary=:all: --python-version 3.12 --platform manylinux2014_x86_64 \
  --platform manylinux_2_17_x86_64 --platform manylinux_2_28_x86_64 --platform any -d .whl.tmp "${pins[@]}"
# antlr4 (omegaconf's) ships only a source archive: pure Python, so one wheel fits every Python
"$pip" wheel -q --no-deps -w .whl.tmp "$(grep -i '^antlr4-python3-runtime==' requirements.lock)"
# what the Kinetix runs never import, to stay under the 64 MiB a device call carries
zip -q -d .whl.tmp/wandb-*.whl 'wandb/bin/*'
[ "${WHEELS:-all}" = kinetix ] || zip -q -d .whl.tmp/mujoco_mjx-*.whl 'mujoco/mjx/test_data/*'
rm -rf .whl && mv .whl.tmp .whl
du -sh .whl
