#!/usr/bin/env bash
# The Debian package of crossvs for a companion computer (packaging/README.md):
#   scripts/package.sh x86_64     target/package/crossvs_<version>_amd64.deb
#   scripts/package.sh aarch64    target/package/crossvs_<version>_arm64.deb
# From a fresh clone on Debian 12 (root or sudo), safe to run again. It installs what it
# needs: apt packages; ONNX Runtime's shared library from the onnxruntime wheel on PyPI
# (pip download of the wheel for the target's platform); for aarch64 Debian's rustc-web
# with its library sources (std is built with -Z build-std, as scripts/check-cross.sh
# does), the aarch64 cross gcc/g++, and a sysroot of Debian's arm64 OpenCV packages,
# downloaded through a private apt state for arm64 and unpacked (not installed) into
# .cache/package/ (kept: a second run downloads nothing). It checks the units
# (packaging/check-units.sh), builds the release binaries (nice 19, only the packaged
# ones), stages the package from packaging/ (units, maintainer scripts, configs, man
# pages, lintian overrides), computes Depends with dpkg-shlibdeps, builds the .deb with
# dpkg-deb and runs lintian on it: any error or warning fails (packaging/README.md says
# what is overridden and why).
#
# Environment: CROSSVS_DEB_REVISION (default 1): the package's version is
# <workspace version>-<revision>; bump it to build an upgrade.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

case "${1:-}" in
    x86_64 | amd64) arch=x86_64 deb_arch=amd64 triple=x86_64-unknown-linux-gnu multiarch=x86_64-linux-gnu ;;
    aarch64 | arm64) arch=aarch64 deb_arch=arm64 triple=aarch64-unknown-linux-gnu multiarch=aarch64-linux-gnu ;;
    *) echo "usage: scripts/package.sh x86_64|aarch64" >&2; exit 2 ;;
esac
ORT_VERSION=1.32.0
revision=${CROSSVS_DEB_REVISION:-1}
upstream=$(sed -n '/^\[workspace.package\]/,/^\[/s/^version = "\(.*\)"/\1/p' Cargo.toml)
[ -n "$upstream" ] || { echo "package: no [workspace.package] version in Cargo.toml" >&2; exit 1; }
version=$upstream-$revision
cache=$root/.cache/package
out=$root/target/package
mkdir -p "$cache" "$out"
t0=$(date +%s)
step() { echo "== package ($arch, $(( $(date +%s) - t0 )) s): $*"; }

# --- 1. system packages ---------------------------------------------------------------
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
APT_PACKAGES=(dpkg-dev python3-venv clang libclang-dev pkg-config lintian)
if [ $arch = x86_64 ]; then
    APT_PACKAGES+=(libopencv-dev)
    # Without rustup's cargo on the PATH, Debian's Rust (the aarch64 build's).
    command -v cargo >/dev/null || APT_PACKAGES+=(rustc-web cargo-web)
else
    APT_PACKAGES+=(rustc-web cargo-web rust-web-src gcc-aarch64-linux-gnu g++-aarch64-linux-gnu libc6-dev-arm64-cross)
fi
missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
    step "installing ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# The units' syntax and command lines (a second; packaging/check-units.sh).
packaging/check-units.sh

# --- 2. ONNX Runtime from its wheel ----------------------------------------------------
# The 1.32.0 wheels are tagged manylinux_2_27/2_28 (glibc >= 2.28; Debian 12 has 2.36):
# manylinux2014 alone (glibc 2.17) matches none of them, so both tags are given.
ort_lib=$cache/onnxruntime-$ORT_VERSION-$arch/libonnxruntime.so.$ORT_VERSION
if [ ! -f "$ort_lib" ]; then
    step "downloading the onnxruntime $ORT_VERSION wheel for $arch"
    [ -x "$cache/pip/bin/pip" ] || python3 -m venv "$cache/pip"
    wheels=$cache/wheels-$arch
    rm -rf "$wheels"
    "$cache/pip/bin/pip" download -q --disable-pip-version-check --no-deps --only-binary=:all: \
        --platform "manylinux2014_$arch" --platform "manylinux_2_28_$arch" \
        --python-version 3.11 --implementation cp -d "$wheels" "onnxruntime==$ORT_VERSION"
    python3 - "$wheels" "$(dirname "$ort_lib")" "$ORT_VERSION" <<'PY'
import glob, os, sys, zipfile
wheels, dest, version = sys.argv[1:]
(wheel,) = glob.glob(os.path.join(wheels, f"onnxruntime-{version}-*.whl"))
os.makedirs(dest, exist_ok=True)
with zipfile.ZipFile(wheel) as z:
    for name, out in [(f"onnxruntime/capi/libonnxruntime.so.{version}", f"libonnxruntime.so.{version}"),
                      ("onnxruntime/ThirdPartyNotices.txt", "ThirdPartyNotices.txt")]:
        with z.open(name) as src, open(os.path.join(dest, out), "wb") as dst:
            dst.write(src.read())
with open(os.path.join(dest, "wheel"), "w") as f:
    f.write(os.path.basename(wheel) + "\n")
PY
fi
ort_wheel=$(cat "$(dirname "$ort_lib")/wheel")

# --- 3. the arm64 OpenCV sysroot (aarch64 only) -----------------------------------------
OPENCV_MODULES=(core imgproc calib3d features2d flann imgcodecs videoio)
sysroot=$cache/sysroot-arm64
if [ $arch = aarch64 ] && [ ! -f "$sysroot/.complete" ]; then
    step "downloading Debian's arm64 OpenCV into $sysroot"
    rm -rf "$sysroot"
    apt_root=$sysroot/apt
    mkdir -p "$apt_root/etc/apt/sources.list.d" "$apt_root/etc/apt/preferences.d" \
        "$apt_root/lists/partial" "$apt_root/archives/partial" "$sysroot/debs" "$sysroot/root" "$sysroot/trees"
    touch "$apt_root/status"
    [ -f /etc/apt/sources.list ] && cp /etc/apt/sources.list "$apt_root/etc/apt/"
    cp /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources "$apt_root/etc/apt/sources.list.d/" 2>/dev/null || true
    # The host's dpkg and apt state are not touched: no `dpkg --add-architecture`.
    apt_arm64=(-o "Dir::Etc=$apt_root/etc/apt" -o "Dir::State::Lists=$apt_root/lists"
        -o "Dir::State::status=$apt_root/status" -o "Dir::Cache=$apt_root"
        -o "Dir::Cache::archives=$apt_root/archives" -o APT::Architecture=arm64
        -o APT::Architectures::=arm64 -o Dir::Etc::trusted=/etc/apt/trusted.gpg
        -o Dir::Etc::trustedparts=/etc/apt/trusted.gpg.d -o Debug::NoLocking=1
        -o APT::Sandbox::User=root)
    apt-get "${apt_arm64[@]}" update -qq || echo "package: apt-get update (arm64) reported errors; trying the download" >&2
    debs=(libc6 libgcc-s1 libstdc++6)
    for m in "${OPENCV_MODULES[@]}"; do debs+=("libopencv-$m-dev" "libopencv-${m}406"); done
    (cd "$sysroot/debs" && apt-get "${apt_arm64[@]}" download -qq "${debs[@]}")
    for f in "$sysroot"/debs/*.deb; do
        dpkg-deb -x "$f" "$sysroot/root"
        # Each package as a build tree with its DEBIAN/ (shlibs, symbols) for dpkg-shlibdeps -S.
        dpkg-deb -R "$f" "$sysroot/trees/$(dpkg-deb -f "$f" Package)"
    done
    touch "$sysroot/.complete"
fi

# --- 4. the release binaries -------------------------------------------------------------
packages=(-p crossvs-servo -p perception_proc -p crossvs-bebop)
features=crossvs-bebop/iceoryx2
bins=(crossvs-servo crossvs-perception crossvs-bebop-emu)
host_cargo=cargo
if [ $arch = aarch64 ] || ! command -v cargo >/dev/null; then
    host_cargo=/usr/bin/cargo
    export RUSTC_BOOTSTRAP=1 RUSTC=/usr/bin/rustc RUSTDOC=/usr/bin/rustdoc
fi
if "$host_cargo" metadata --no-deps --format-version 1 --locked 2>/dev/null |
    python3 -c 'import json, sys; sys.exit(0 if any(p["name"] == "crossvs-mavlink" for p in json.load(sys.stdin)["packages"]) else 1)'; then
    packages+=(-p crossvs-mavlink)
    features+=,crossvs-mavlink/iceoryx2
    bins+=(crossvs-mavlink-emu)
fi
step "building ${bins[*]} (release, $triple)"
# The packaged binaries are stripped: no debug info to build (the release profile's debug = 1).
export CARGO_PROFILE_RELEASE_DEBUG=0
if [ $arch = x86_64 ]; then
    nice -n 19 "$host_cargo" build --release --locked "${packages[@]}" --features "$features" --bins
    bindir=target/release
    strip=strip
else
    # Debian's toolchain by full path (rustup's proxies have no library sources for
    # build-std), the aarch64 cross gcc as linker and C/C++ compiler, libclang's view of
    # the aarch64 headers for iceoryx2's bindgen, and OpenCV from the sysroot. The OpenCV
    # libraries' own dependencies (ffmpeg, gdal, tbb, ...) are not in the sysroot: the link
    # leaves the symbols those libraries take from them to the loader (dpkg's Depends
    # brings them on the device).
    export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
    export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUSTFLAGS="-C link-arg=-Wl,--allow-shlib-undefined"
    export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
    export CXX_aarch64_unknown_linux_gnu=aarch64-linux-gnu-g++
    export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
    export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--sysroot=/usr/aarch64-linux-gnu"
    export OPENCV_LINK_PATHS=$sysroot/root/usr/lib/aarch64-linux-gnu
    export OPENCV_INCLUDE_PATHS=$sysroot/root/usr/include/opencv4,$sysroot/root/usr/include/aarch64-linux-gnu/opencv4
    OPENCV_LINK_LIBS=$(printf 'opencv_%s,' "${OPENCV_MODULES[@]}")
    export OPENCV_LINK_LIBS=${OPENCV_LINK_LIBS%,}
    # The bindings generator parses the headers with libclang, adding the include folders
    # that the `clang` it finds lists (clang-sys's Clang::find: $CLANG_PATH first): the
    # host's, x86-64 glibc's among them, unless that clang is one for aarch64 (Debian's
    # clang finds the aarch64 cross gcc's C++ and glibc headers by --target alone).
    clang_a64=$cache/clang-aarch64
    printf '#!/bin/sh\nexec clang --target=aarch64-linux-gnu "$@"\n' > "$clang_a64"
    chmod 755 "$clang_a64"
    export CLANG_PATH=$clang_a64
    export OPENCV_CLANG_ARGS="--target=aarch64-linux-gnu"
    nice -n 19 /usr/bin/cargo build --release --locked "${packages[@]}" --features "$features" --bins \
        --target $triple -Z build-std=std,panic_abort --target-dir target/cross
    bindir=target/cross/$triple/release
    strip=aarch64-linux-gnu-strip
fi
machine=$( [ $arch = x86_64 ] && echo X86-64 || echo AArch64 )
for b in "${bins[@]}"; do
    [[ $(readelf -h "$bindir/$b") == *"Machine:"*"$machine"* ]] ||
        { echo "package: $bindir/$b is not an $arch binary" >&2; exit 1; }
done

# --- 5. the package's tree --------------------------------------------------------------
step "staging"
stage=$out/crossvs_${version}_$deb_arch
rm -rf "$stage"
mkdir -p "$stage/DEBIAN"
d() { install -d -m 0755 "$stage/$1"; }
d usr/bin; d usr/lib/crossvs; d usr/share/crossvs/examples; d usr/share/doc/crossvs/onnxruntime
d etc/crossvs; d lib/systemd/system; d usr/share/man/man1
[ ! -f packaging/lintian-overrides ] || d usr/share/lintian/overrides
for b in "${bins[@]}"; do
    install -m 0755 "$bindir/$b" "$stage/usr/bin/$b"
    $strip --strip-unneeded --remove-section=.comment --remove-section=.note "$stage/usr/bin/$b"
    gzip -9nc "packaging/man/$b.1" > "$stage/usr/share/man/man1/$b.1.gz"
    chmod 0644 "$stage/usr/share/man/man1/$b.1.gz"
done
install -m 0644 "$ort_lib" "$stage/usr/lib/crossvs/"
install -m 0644 perception_proc/models/car_keypoints.onnx perception_proc/models/car_keypoints.md "$stage/usr/share/crossvs/"

# /etc/crossvs/servo.toml: targets/processes/servo/config/bebop.toml with the flight log
# in /var/lib/crossvs/flights and the loop pinned to CPU 0 (perception is on 1-3). Each
# edit must apply: a changed bebop.toml fails the build rather than ship a silent miss.
edit() { # FILE FROM TO: replace the one line FROM (a fixed string) with TO
    grep -qxF -- "$2" "$1" || { echo "package: '$2' is no longer a line of $1: update scripts/package.sh" >&2; exit 1; }
    python3 - "$1" "$2" "$3" <<'PY'
import sys
path, old, new = sys.argv[1:]
text = open(path).read().split("\n")
open(path, "w").write("\n".join(new if line == old else line for line in text))
PY
}
servo_toml=$stage/etc/crossvs/servo.toml
cp targets/processes/servo/config/bebop.toml "$servo_toml"
edit "$servo_toml" '# this file. Join the drone'"'"'s Wi-Fi first (the drone is 192.168.42.1); see the README'"'"'s' \
    '# this file. Installed by the crossvs package as /etc/crossvs/servo.toml (a conffile: your
# edits are kept on upgrade), run by crossvs-servo.service. Join the drone'"'"'s Wi-Fi first
# (the drone is 192.168.42.1); see the README'"'"'s'
edit "$servo_toml" '# cpu = 1               # pin the loop thread to a CPU' \
    'cpu = 0                 # pin the loop thread to a CPU (crossvs-perception.service: CPUAffinity=1-3)'
edit "$servo_toml" 'path = "bebop_flight.mcap"' \
    'path = "/var/lib/crossvs/flights/flight.mcap"   # a default name: flight-2.mcap, ... when taken'
chmod 0644 "$servo_toml"
# The emulator's bench config (the demo's, targets/processes/servo/config/demo_bebop_emu.toml),
# logging where the flights go.
emu_toml=$stage/usr/share/crossvs/examples/servo-bebop-emu.toml
cp targets/processes/servo/config/demo_bebop_emu.toml "$emu_toml"
edit "$emu_toml" 'ring_capacity = 8192' 'path = "/var/lib/crossvs/flights/flight.mcap"
ring_capacity = 8192'
chmod 0644 "$emu_toml"
install -m 0644 packaging/etc/perception.env "$stage/etc/crossvs/perception.env"
install -m 0644 perception_proc/bebop2.sdp "$stage/etc/crossvs/bebop2.sdp"
# The perception unit and perception.env name the library by its version.
for f in packaging/systemd/crossvs-perception.service packaging/etc/perception.env; do
    grep -q "/usr/lib/crossvs/libonnxruntime.so.$ORT_VERSION\b" "$f" ||
        { echo "package: $f does not name libonnxruntime.so.$ORT_VERSION: update it" >&2; exit 1; }
done
install -m 0644 packaging/systemd/crossvs-perception.service packaging/systemd/crossvs-servo.service \
    "$stage/lib/systemd/system/"
[ ! -f packaging/lintian-overrides ] || install -m 0644 packaging/lintian-overrides "$stage/usr/share/lintian/overrides/crossvs"
(cd "$stage/etc" && find crossvs -type f | sort | sed 's|^|/etc/|') > "$stage/DEBIAN/conffiles"
for s in postinst prerm postrm; do install -m 0755 "packaging/debian/$s" "$stage/DEBIAN/$s"; done

# Documentation: the copyright (with the statically linked crates' licenses), the changelog.
docs=$stage/usr/share/doc/crossvs
commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
export SOURCE_DATE_EPOCH=${SOURCE_DATE_EPOCH:-$(git log -1 --format=%ct 2>/dev/null || date +%s)}
crates=$("$host_cargo" tree --locked "${packages[@]}" --features "$features" --target $triple \
    -e normal --prefix none --format '{p}: {l}' 2>/dev/null | sed 's| ([/*][^)]*)||' | sort -u |
    grep -v '^crossvs\|^firmware_core\|^shm_schemas\|^perception_proc' | sed 's/^/ /')
# The years of the commits (the build's, outside a git checkout).
first=$(git log --format=%ad --date=format:%Y 2>/dev/null | sort -n | sed -n 1p)  # no head: SIGPIPE
last=$(git log -1 --format=%ad --date=format:%Y 2>/dev/null || true)
years=${first:-$(date -u -d "@$SOURCE_DATE_EPOCH" +%Y)}
[ -z "$last" ] || [ "$last" = "$years" ] || years=$years-$last
python3 - packaging/debian/copyright.in "$docs/copyright" "$ORT_VERSION" "$ort_wheel" "$triple" "$crates" "$years" <<'PY'
import sys
src, dst, ort, wheel, triple, crates, years = sys.argv[1:]
text = open(src).read()
for k, v in {"@ORT_VERSION@": ort, "@ORT_WHEEL@": wheel, "@TRIPLE@": triple, "@CRATES@": crates,
             "@YEARS@": years}.items():
    text = text.replace(k, v)
open(dst, "w").write(text)
PY
chmod 0644 "$docs/copyright"
{
    echo "crossvs ($version) bookworm; urgency=medium"
    echo
    echo "  * crossvs $upstream (git $commit) for $deb_arch, built by scripts/package.sh."
    echo
    echo " -- crossvs developers <crossvs@example.invalid>  $(date -u -R -d "@$SOURCE_DATE_EPOCH")"
} | gzip -9n > "$docs/changelog.Debian.gz"
gzip -9nc packaging/README.md > "$docs/README.md.gz"
gzip -9nc "$(dirname "$ort_lib")/ThirdPartyNotices.txt" > "$docs/onnxruntime/ThirdPartyNotices.txt.gz"
chmod 0644 "$docs"/*.gz "$docs"/onnxruntime/*.gz

# --- 6. Depends from the binaries (dpkg-shlibdeps) -------------------------------------------
step "dpkg-shlibdeps"
shl=$out/shlibdeps-$deb_arch
rm -rf "$shl"; mkdir -p "$shl/debian"
printf 'Source: crossvs\n\nPackage: crossvs\nArchitecture: any\n' > "$shl/debian/control"
objects=()
for b in "${bins[@]}"; do objects+=("-e$stage/usr/bin/$b"); done
objects+=("-e$stage/usr/lib/crossvs/libonnxruntime.so.$ORT_VERSION")
if [ $arch = x86_64 ]; then
    shlibs=$(cd "$shl" && dpkg-shlibdeps -O "${objects[@]}")
else
    trees=()
    for t in "$sysroot"/trees/*; do trees+=("-S$t"); done
    shlibs=$(cd "$shl" && DEB_HOST_ARCH=arm64 DEB_HOST_MULTIARCH=$multiarch \
        dpkg-shlibdeps -O "-l$sysroot/root/usr/lib/$multiarch" "-l$sysroot/root/lib/$multiarch" \
        "${trees[@]}" "${objects[@]}")
fi
depends=$(sed -n 's/^shlibs:Depends=//p' <<<"$shlibs")
[ -n "$depends" ] || { echo "package: dpkg-shlibdeps gave no Depends" >&2; exit 1; }
depends="$depends, adduser"

size=$(du -sk --exclude=DEBIAN "$stage" | cut -f1)
sed -e "s/@VERSION@/$version/" -e "s/@ARCH@/$deb_arch/" -e "s/@INSTALLED_SIZE@/$size/" \
    -e "s/@DEPENDS@/$depends/" packaging/debian/control.in > "$stage/DEBIAN/control"
(cd "$stage" && find . -type f ! -path './DEBIAN/*' -printf '%P\0' | sort -z | xargs -0 md5sum) > "$stage/DEBIAN/md5sums"
chmod 0644 "$stage/DEBIAN/control" "$stage/DEBIAN/conffiles" "$stage/DEBIAN/md5sums"

# --- 7. the .deb and lintian -----------------------------------------------------------------
deb=$out/crossvs_${version}_$deb_arch.deb
step "dpkg-deb --build $deb"
dpkg-deb --root-owner-group -Zxz --build "$stage" "$deb" >/dev/null
dpkg-deb --info "$deb" | sed -n 's/^ \(Version\|Architecture\|Installed-Size\|Depends\):/  \1:/p'
step "lintian"
lintian --fail-on error,warning --info "$deb"
echo "package: ok: $deb ($(du -h "$deb" | cut -f1), $(( $(date +%s) - t0 )) s)"
