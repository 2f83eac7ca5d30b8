#!/usr/bin/env bash
# Print the path of a libLLVM that Dr.Jit's LLVM backend can use, installing libllvm19 with apt
# when none is present. Debian 12 ships libLLVM 14/15/16, which abort on min/max kernels.
set -u
find_llvm() {
  for v in 21 20 19 18 17; do
    for d in /usr/lib/x86_64-linux-gnu /usr/lib/aarch64-linux-gnu /usr/lib /usr/local/lib; do
      for f in "$d/libLLVM.so.$v".* "$d/libLLVM-$v.so" "$d/libLLVM.so.$v"; do
        [ -e "$f" ] && { echo "$f"; return 0; }
      done
    done
  done
  return 1
}
if p=$(find_llvm); then echo "$p"; exit 0; fi
if command -v apt-get >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  { $SUDO apt-get install -y -q libllvm19 || { $SUDO apt-get update -q && $SUDO apt-get install -y -q libllvm19; }; } >&2
fi
if p=$(find_llvm); then echo "$p"; exit 0; fi
echo "fiberlab: no usable libLLVM (>= 17) found and 'apt-get install libllvm19' failed" >&2
exit 1
