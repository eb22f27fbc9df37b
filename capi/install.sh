#!/usr/bin/env bash
# Installs the C ABI the usual way: the shared library under its SONAME with the standard
# links, the static library, the header and a pkg-config file.
#
#   capi/install.sh [PREFIX]        # default /usr/local; e.g. capi/install.sh "$HOME/.local"
#
# then `cc main.c $(pkg-config --cflags --libs deepavo)` (PKG_CONFIG_PATH=PREFIX/lib/pkgconfig
# when PREFIX is not a system one; add -Wl,-rpath,PREFIX/lib or set LD_LIBRARY_PATH), or
# `pkg-config --static --libs deepavo` with the static library.
#
# It builds the library (cargo build --release -p deepavo-capi) unless DEEPAVO_LIB_DIR names
# a folder that already holds libdeepavo.so and libdeepavo.a.
set -euo pipefail
cd "$(dirname "$0")/.."
PREFIX="${1:-/usr/local}"
VERSION="$(sed -n '/^\[workspace.package\]/,/^\[/s/^version = "\(.*\)"/\1/p' Cargo.toml)"
MAJOR="${VERSION%%.*}"
if [ -z "$VERSION" ]; then
    echo "install.sh: no [workspace.package] version in Cargo.toml" >&2
    exit 2
fi
LIB_DIR="${DEEPAVO_LIB_DIR:-}"
if [ -z "$LIB_DIR" ]; then
    cargo build --release -p deepavo-capi
    LIB_DIR="target/release"
fi
for f in libdeepavo.so libdeepavo.a; do
    if [ ! -f "$LIB_DIR/$f" ]; then
        echo "install.sh: no $f in $LIB_DIR" >&2
        exit 2
    fi
done
mkdir -p "$PREFIX/lib/pkgconfig" "$PREFIX/include"
install -m 0755 "$LIB_DIR/libdeepavo.so" "$PREFIX/lib/libdeepavo.so.$VERSION"
ln -sfn "libdeepavo.so.$VERSION" "$PREFIX/lib/libdeepavo.so.$MAJOR"
ln -sfn "libdeepavo.so.$MAJOR" "$PREFIX/lib/libdeepavo.so"
install -m 0644 "$LIB_DIR/libdeepavo.a" "$PREFIX/lib/libdeepavo.a"
install -m 0644 include/deepavo.h "$PREFIX/include/deepavo.h"
cat >"$PREFIX/lib/pkgconfig/deepavo.pc" <<PC
prefix=$PREFIX
libdir=\${prefix}/lib
includedir=\${prefix}/include

Name: deepavo
Description: DeepAVO monocular visual odometry (WGSL on wgpu, CPU backend): a streaming odometer
Version: $VERSION
Libs: -L\${libdir} -ldeepavo
Libs.private: -lm -ldl -lpthread
Cflags: -I\${includedir}
PC
echo "installed deepavo $VERSION into $PREFIX (lib/libdeepavo.so.$VERSION, lib/libdeepavo.a, include/deepavo.h, lib/pkgconfig/deepavo.pc)"
