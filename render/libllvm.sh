#!/usr/bin/env bash
# Make a libLLVM 16+ available to Mitsuba's llvm_ad_mono variant (LLVM 15 and older abort the process).
# Usage: bash render/libllvm.sh VENV   (VENV: a virtual environment with mitsuba installed; setup.sh passes .venv)
#
# 1. A system libLLVM 16+ (the folders render/libllvm.py searches): nothing to do.
# 2. Root, or password-less sudo: apt-get install Debian's libllvm19.
# 3. Neither: apt-get download the same package (no root needed) and unpack it into VENV/llvm, the folder
#    render/libllvm.py also searches. The system is not changed. The copy is kept only if Mitsuba can render
#    with it (its libraries come from the system's package manager, which did not check them). A startup hook
#    in VENV's site-packages then points Dr.Jit at the copy in every Python of VENV (render.libllvm.sync_startup_hook).
# Any failure leaves a warning, never a failed set-up: rendering then falls back to Mitsuba's scalar variant.
set -uo pipefail
venv=$(cd "${1:?usage: bash render/libllvm.sh VENV}" && pwd) || exit 1
local_dir="$venv/llvm"
PACKAGE=libllvm19

found() { # render/libllvm.py's choice: DRJIT_LIBLLVM_PATH, else the system's and VENV/llvm's libLLVM 16+
  "$venv/bin/python" -c "from render.libllvm import find_libllvm; print(find_libllvm()[0] or '')" 2>/dev/null
}
renders_with() { # can llvm_ad_mono evaluate a kernel with this library? (render.libllvm tries it in a child process)
  "$venv/bin/python" -c "import sys; from render.libllvm import renders_with; sys.exit(not renders_with(sys.argv[1]))" "$1" \
    >/dev/null 2>&1
}
hook() { # the startup hook for the copy in VENV/llvm if $1 is that copy, else none
  "$venv/bin/python" -c "import sys; from render.libllvm import sync_startup_hook; sync_startup_hook(sys.argv[1] or None)" \
    "${1:-}" 2>/dev/null || echo "libllvm: warning: could not write or remove the startup hook in $venv (set DRJIT_LIBLLVM_PATH yourself)"
}
ok() { # the library render/libllvm.py chooses now, if Mitsuba renders with it; a broken copy of ours is removed
  lib=$(found)
  [ -n "$lib" ] || return 1
  renders_with "$lib" && { hook "$lib"; echo "libllvm: $lib"; return 0; }
  echo "libllvm: warning: Mitsuba cannot run with $lib (a library it needs is missing?)"
  [[ $lib == "$local_dir"/* ]] && rm -rf "$local_dir"
  return 1
}

hook "" # an old hook would make the copy the user's choice: choose afresh
ok && exit 0
if command -v apt-get >/dev/null; then
  as_root=none
  if [ "$(id -u)" = 0 ]; then as_root=""; elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then as_root=sudo; fi
  if [ "$as_root" != none ]; then
    echo "libllvm: installing Debian's $PACKAGE ${as_root:+with sudo }for Mitsuba's llvm_ad_mono variant"
    { $as_root apt-get update -qq && $as_root apt-get install -y -qq "$PACKAGE" >/dev/null; } || echo "libllvm: warning: could not install $PACKAGE"
    ok && exit 0
  fi
  if command -v dpkg-deb >/dev/null; then
    echo "libllvm: unpacking Debian's $PACKAGE into $local_dir without installing it (the system is not changed)"
    tmp=$(mktemp -d)
    if (cd "$tmp" && apt-get download -qq "$PACKAGE" >/dev/null 2>&1) && dpkg-deb -x "$tmp"/"$PACKAGE"_*.deb "$tmp/root"; then
      rm -rf "$local_dir" && mv "$tmp/root" "$local_dir"
    else
      echo "libllvm: warning: apt-get download $PACKAGE failed (no package list? apt-get update needs root)"
    fi
    rm -rf "$tmp"
    ok && exit 0
  fi
fi
echo "libllvm: warning: no usable libLLVM 16+; rendering falls back to Mitsuba's slower scalar variant." \
  "Install it with: apt-get install $PACKAGE (or set DRJIT_LIBLLVM_PATH)"
exit 0
