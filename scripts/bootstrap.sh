#!/usr/bin/env bash
# Make .venv-<version> for one supported Blender: Debian packages if missing, then pinned wheels.
# Usage: scripts/bootstrap.sh 4.5|5.3
set -euo pipefail
version="$1"
here="$(cd "$(dirname "$0")/.." && pwd)"
venv="$here/.venv-$version"
req="$here/requirements/bpy-$version.txt"
stamp="$venv/.installed"
[ -f "$req" ] || { echo "bootstrap: no requirements/bpy-$version.txt (supported: 4.5, 5.3)" >&2; exit 2; }

# Each bpy wheel is built for one Python: 4.5 LTS for 3.11, 5.3 for 3.13.
case "$version" in
  4.5) pyver=3.11 ;;
  *) pyver=3.13 ;;
esac

find_python() {
  local p
  p="$(command -v "python$pyver" 2>/dev/null || true)"
  # A pyenv shim is on PATH even when that version is not the active one: ask pyenv directly.
  if [ -n "$p" ] && ! "$p" -c 'import sys' >/dev/null 2>&1; then p=""; fi
  if [ -z "$p" ] && command -v pyenv >/dev/null 2>&1; then
    local v
    v="$(pyenv versions --bare 2>/dev/null | grep -E "^${pyver//./\\.}(\.[0-9]+)?$" | sort -V | tail -n 1 || true)"
    if [ -n "$v" ] && [ -x "$(pyenv prefix "$v")/bin/python$pyver" ]; then p="$(pyenv prefix "$v")/bin/python$pyver"; fi
  fi
  # pyenv's versions folder even when pyenv itself is not on PATH (a CI shell, cron).
  if [ -z "$p" ]; then
    p="$(ls -d "${PYENV_ROOT:-$HOME/.pyenv}"/versions/"$pyver"*/bin/python"$pyver" 2>/dev/null | sort -V | tail -n 1 || true)"
  fi
  echo "$p"
}

# bpy needs EGL/GL (Mesa's llvmpipe where there is no GPU) and a few X libraries at load time.
debs="libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglx-mesa0 libxi6 libxxf86vm1 libxfixes3 libxrender1 libxkbcommon0 libsm6 libice6 libx11-6 libxext6"
missing=""
for d in $debs; do dpkg -s "$d" >/dev/null 2>&1 || missing="$missing $d"; done
py="$(find_python)"
if [ -z "$py" ] && [ "$pyver" = 3.11 ]; then missing="$missing python3.11 python3.11-venv"; fi
if [ -n "$missing" ]; then
  echo "bootstrap: installing Debian packages:$missing"
  sudo_cmd=""; [ "$(id -u)" = 0 ] || sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq $missing
  py="$(find_python)"
fi
if [ -z "$py" ] && [ "$pyver" = 3.13 ]; then
  # Debian 12 ships no Python 3.13: try its package (newer Debian), then say what to install.
  sudo_cmd=""; [ "$(id -u)" = 0 ] || sudo_cmd="sudo"
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq python3.13 python3.13-venv >/dev/null 2>&1 || true
  py="$(find_python)"
fi
if [ -z "$py" ]; then
  echo "bootstrap: Blender $version needs Python $pyver, and none was found (python$pyver on PATH or pyenv)." >&2
  echo "bootstrap: fix: 'pyenv install $pyver' (or your distribution's python$pyver and python$pyver-venv), then run make again." >&2
  exit 2
fi

if [ -f "$stamp" ] && cmp -s "$req" "$stamp"; then exit 0; fi
echo "bootstrap: creating $venv from $req with $py"
rm -rf "$venv"
"$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q -r "$req"
cp "$req" "$stamp"
