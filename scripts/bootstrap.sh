#!/usr/bin/env bash
# One-shot, idempotent set-up: system packages, a project-local Mesa lavapipe (software Vulkan for
# SAPIEN cameras), the .venv with torch first, then the project. A second run installs nothing.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
DEPS="$ROOT/.deps"
log() { printf '[setup] %s\n' "$*"; }

SUDO=""
if [ "$(id -u)" != "0" ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else SUDO="__none__"; fi
fi

# ---------------------------------------------------------------- 1. Debian packages
# libusb: open3d's import; libvulkan1 + libllvm15 + the X/drm libs: what lavapipe links against;
# chromium: the browser tests of the studio.
SYS_PKGS=(libusb-1.0-0 libvulkan1 libllvm15 libdrm-amdgpu1 libdrm2 libelf1 libexpat1 libwayland-client0
          libx11-xcb1 libxcb-dri3-0 libxcb-present0 libxcb-randr0 libxcb-shm0 libxcb-sync1 libxcb-xfixes0
          libxshmfence1 libzstd1 zlib1g chromium)
missing=()
if command -v dpkg-query >/dev/null 2>&1; then
  for p in "${SYS_PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
fi
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$SUDO" = "__none__" ]; then
    log "missing Debian packages: ${missing[*]} (not root and no sudo: install them yourself)"; exit 1
  fi
  log "installing Debian packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# ---------------------------------------------------------------- 2. Mesa >= 25 lavapipe, project-local
# Debian bookworm's Mesa 22.3 lavapipe lacks descriptorBindingPartiallyBound, which SAPIEN needs; the
# bookworm-backports build (25.x) works. It is unpacked under .deps/mesa, never installed system-wide;
# afford_studio/_vulkan.py points VK_ICD_FILENAMES at it when no hardware Vulkan driver is present.
if [ ! -f "$DEPS/mesa/lvp_icd.json" ] && command -v apt-get >/dev/null 2>&1 && [ "$(uname -m)" = "x86_64" ]; then
  log "fetching Mesa lavapipe from bookworm-backports into .deps/mesa"
  rm -rf "$DEPS/apt" "$DEPS/debs" "$DEPS/mesa.tmp"
  mkdir -p "$DEPS/apt/lists/partial" "$DEPS/apt/empty" "$DEPS/debs" "$DEPS/mesa.tmp"
  keyring=/usr/share/keyrings/debian-archive-keyring.gpg
  # the machine's own Debian mirror (deb822 .sources or classic sources.list), never a guessed host
  # shellcheck source=scripts/apt_mirror.sh
  . "$ROOT/scripts/apt_mirror.sh"
  if ! mirror="$(debian_mirror bookworm)"; then
    log "no apt source for Debian bookworm is configured (looked in /etc/apt/sources.list and"
    log "/etc/apt/sources.list.d/*.sources, *.list); add your mirror there, then run this again"
    exit 1
  fi
  echo "deb [signed-by=$keyring] $mirror bookworm-backports main" > "$DEPS/apt/sources.list"
  APT_OPTS=(-o "Dir::Etc::SourceList=$DEPS/apt/sources.list" -o "Dir::Etc::SourceParts=$DEPS/apt/empty"
            -o "Dir::State::Lists=$DEPS/apt/lists" -o "Debug::NoLocking=1")
  apt-get "${APT_OPTS[@]}" update -qq
  (cd "$DEPS/debs" && apt-get "${APT_OPTS[@]}" download -qq \
      mesa-vulkan-drivers/bookworm-backports libdrm2/bookworm-backports libdrm-amdgpu1/bookworm-backports 2>/dev/null)
  for f in "$DEPS"/debs/*.deb; do dpkg-deb -x "$f" "$DEPS/mesa.tmp"; done
  lib="$(find "$DEPS/mesa.tmp" -name libvulkan_lvp.so | head -n1)"
  [ -n "$lib" ] || { log "libvulkan_lvp.so not found in the downloaded Mesa"; exit 1; }
  rm -rf "$DEPS/mesa" && mv "$DEPS/mesa.tmp" "$DEPS/mesa"
  lib="${lib/mesa.tmp/mesa}"
  "${PYTHON:-python3}" - "$lib" "$DEPS/mesa/lvp_icd.json" <<'PY'
import json, sys
lib, out = sys.argv[1], sys.argv[2]
json.dump({"file_format_version": "1.0.0", "ICD": {"library_path": lib, "api_version": "1.4.305"}}, open(out + ".tmp", "w"), indent=1)
import os; os.replace(out + ".tmp", out)
PY
  rm -rf "$DEPS/debs"
fi

# ---------------------------------------------------------------- 3. Python environment
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  "$PY" -m venv .venv
fi
# constraints.txt pins the tested environment exactly (pyproject.toml states ranges): every install below
# goes through it, so a fresh .venv is the one the tests passed in. torch comes first and alone, at the
# version constraints.txt names (the CPU wheel on this machine's disk).
stamp=".venv/.afford-studio-installed"
want="$(cat pyproject.toml scripts/bootstrap.sh constraints.txt | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  torch_pin="$(grep -E '^torch==' constraints.txt || true)"
  [ -n "$torch_pin" ] || { log "constraints.txt names no torch==VERSION"; exit 1; }
  log "installing Python packages into .venv ($torch_pin first, alone; then the project with -c constraints.txt)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -c constraints.txt "$torch_pin"
  .venv/bin/python -m pip install -q -c constraints.txt -e ".[dev]"
  echo "$want" > "$stamp"
fi
log "ready"
