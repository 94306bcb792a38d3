#!/usr/bin/env bash
# What CI runs, and what to run before sending a change: installs the offscreen renderer's
# system packages when missing (Mesa's lavapipe CPU Vulkan driver), then formats-checks, lints,
# and runs every test. The rendering tests fail loudly if no wgpu adapter is found.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || need+=(mesa-vulkan-drivers)
ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1' || need+=(libvulkan1)
# node and npm run the Khronos glTF-Validator below.
command -v npm >/dev/null 2>&1 || need+=(nodejs npm)
if [ ${#need[@]} -gt 0 ]; then
  echo "installing ${need[*]} (lavapipe for offscreen rendering; node for the glTF-Validator)"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

# Mesa's device-select layer complains about XDG_RUNTIME_DIR on headless machines; it is harmless.
export NODEVICE_SELECT=1

# The Khronos glTF-Validator (npm `gltf-validator`, pinned in package-lock.json), which
# tests/it/export.rs runs on every GLB it exports; that test fails without it unless
# GRASPHOI_SKIP_GLTF_VALIDATOR=1.
npm ci --no-audit --no-fund

cargo fmt --all --check
cargo clippy --locked --all-targets -- -D warnings
cargo test --locked
