#!/usr/bin/env bash
# System packages the project needs: a libLLVM that Dr.Jit 1.5's LLVM backend
# accepts (>= 17; Debian 12's default 14 is refused, 15/16 abort the process).
set -euo pipefail
have_llvm() {
  local f
  for f in /usr/lib/*/libLLVM-1[7-9]*.so* /usr/lib/*/libLLVM-[2-9][0-9]*.so* \
           /usr/lib/*/libLLVM.so.1[7-9]* /usr/lib/*/libLLVM.so.[2-9][0-9]* \
           /usr/lib/llvm-1[7-9]/lib/libLLVM*.so* /usr/lib/llvm-[2-9][0-9]/lib/libLLVM*.so*; do
    [ -e "$f" ] && return 0
  done
  return 1
}
if have_llvm; then
  exit 0
fi
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  echo "[setup] installing libllvm19 (Dr.Jit's LLVM backend needs libLLVM >= 17)"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19
else
  echo "[setup] no apt-get: install libLLVM >= 17 yourself and set DRJIT_LIBLLVM_PATH" >&2
  exit 1
fi
