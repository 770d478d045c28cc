#!/usr/bin/env bash
# Writes a relocatable install of the built binaries (`make dist`):
#
#   dist/iob-<version>-linux-x86_64/
#     bin/iob, bin/iob-core     run path $ORIGIN/../lib: no path into a venv is left in them
#     lib/                      libtorch (CPU; with --cuda also its CUDA backend), libmujoco
#     share/metaworld/assets/   the Meta-World 3.1.1 assets the port loads
#     configs/, sources/        so that `bin/iob launch --config configs/quickstart.toml` runs
#     BUILD                     version, commit, torch and MuJoCo versions
#
# The folder can be moved or copied to any x86_64 Linux host with glibc ≥ the build host's;
# nothing else is needed there (no Python, no ~/.cache/iob). `bin/iob` points the port at
# share/metaworld unless IOB_METAWORLD_DIR is set; IOB_LIB_DIR names another library folder
# (for example a site's own CUDA libtorch of the same version).
#
# Options:
#   --out DIR      parent folder (default: dist)
#   --bin-dir DIR  where the built iob and iob-core are (default: target/release)
#   --cuda         also libtorch's CUDA backend and the NVIDIA libraries it links (~3 GB)
#   --link         hard-link the libraries instead of copying them (same file system only;
#                  for tests, which would otherwise copy ~0.5 GB)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
out="$root/dist"
bin_dir="$root/target/release"
cuda=0
link=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --bin-dir) bin_dir="$2"; shift 2 ;;
    --cuda) cuda=1; shift ;;
    --link) link=1; shift ;;
    *) echo "dist: unknown option $1; see the header of $0" >&2; exit 2 ;;
  esac
done

step() { printf '\033[1m[dist]\033[0m %s\n' "$*"; }
die() { echo "dist: $*" >&2; exit 1; }

for exe in iob iob-core; do
  [[ -x "$bin_dir/$exe" ]] || die "$bin_dir/$exe is missing; build it first with: make build"
done
python="$(bash "$here/setup.sh" --print-python)"
[[ -x "$python" ]] || die "the setup venv ($python) is missing; run: make setup"
venv="$(cd "$(dirname "$python")/.." && pwd)"
patchelf="$venv/bin/patchelf"
[[ -x "$patchelf" ]] || die "$patchelf is missing (deploy/requirements-test.txt); run: make setup"
site="$("$python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"

version="$(sed -n 's/^version = "\(.*\)"/\1/p' "$root/Cargo.toml" | head -1)"
[[ -n "$version" ]] || die "no version in $root/Cargo.toml"
dest="$out/iob-$version-linux-x86_64"
step "writing $dest"
rm -rf "$dest"
mkdir -p "$dest/bin" "$dest/lib" "$dest/share/metaworld"

put() { # put SRC DEST_FILE: a copy, or a hard link with --link (copy where linking fails)
  if [[ $link == 1 ]] && ln "$(readlink -f "$1")" "$2" 2>/dev/null; then return; fi
  cp -L "$1" "$2"
}

# The shared libraries the binaries resolve into the venv, with their dependencies: every
# `ldd` line whose target lies under the venv, stored flat under its soname. libtorch's own
# run path includes $ORIGIN, so the flat folder also satisfies its dependencies.
closure() { ldd "$1" | awk -v venv="$venv" '$2 == "=>" && index($3, venv) == 1 { print $1, $3 }'; }
libs="$(closure "$bin_dir/iob-core")"
if [[ $cuda == 1 ]]; then
  [[ -f "$site/torch/lib/libtorch_cuda.so" ]] || die "the venv's torch has no CUDA backend"
  libs+=$'\n'"libtorch_cuda.so $site/torch/lib/libtorch_cuda.so"
  libs+=$'\n'"$(closure "$site/torch/lib/libtorch_cuda.so")"
fi
[[ "$libs" == *libtorch_cpu.so* && "$libs" == *libmujoco.so* ]] \
  || die "ldd of $bin_dir/iob-core did not resolve libtorch and libmujoco into $venv"
while read -r soname path; do
  [[ -n "$soname" && ! -e "$dest/lib/$soname" ]] || continue
  put "$path" "$dest/lib/$soname"
done <<< "$libs"
step "$(ls "$dest/lib" | wc -l) libraries, $(du -sh "$dest/lib" | cut -f1)"

# The binaries, with their absolute run path (into the venv) replaced by $ORIGIN/../lib.
# DT_RPATH rather than DT_RUNPATH so that it also covers the libraries' own dependencies.
for exe in iob iob-core; do
  cp "$bin_dir/$exe" "$dest/bin/$exe"
  "$patchelf" --force-rpath --set-rpath '$ORIGIN/../lib' "$dest/bin/$exe"
done

cp -r "$site/metaworld/assets" "$dest/share/metaworld/assets"
cp -r "$root/configs" "$dest/configs"
mkdir -p "$dest/sources"
cp "$root"/sources/*.safetensors "$root"/sources/*.json "$root/sources/README.md" "$dest/sources/"

{
  echo "iob $version"
  echo "commit $(git -C "$root" rev-parse HEAD 2>/dev/null || echo unknown)"
  echo "torch $("$python" -c 'import torch; print(torch.__version__)')"
  echo "mujoco 3.17.0, metaworld assets 3.1.1"
  echo "cuda $([[ $cuda == 1 ]] && echo yes || echo no)"
} > "$dest/BUILD"
step "done: $dest ($(du -sh "$dest" | cut -f1)); try: $dest/bin/iob env bench --task reach-v3 --steps 2000"
