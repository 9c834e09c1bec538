#!/usr/bin/env bash
# Fetch the real assets the ignored (heavy) tests and the OpenCV yardstick use, into
# <repo>/.assets/ (git-ignored). Idempotent: a finished step leaves a stamp file and is skipped on
# the next run. Versions and sha256 sums are pinned; a mismatch aborts with a clear message.
#
#   .assets/opencv-doc/   Debian opencv-doc 4.6.0 sample data (graf1.png, graf3.png, H1to3p.xml,
#                         tree.avi, box.png, ...), from `apt-get download` + `dpkg-deb -x`
#   .assets/skimage/      the scikit-image wheel's skimage/data/* photos (textures, warps)
#   .assets/ffmpeg/ffmpeg the static ffmpeg from the imageio-ffmpeg wheel (video decoding)
#   .assets/venv/         a Python venv with opencv-python-headless + numpy (yardstick only)
#
# Usage: scripts/setup-assets.sh            (run from anywhere; needs apt-get, pip, python3)
#        MADIFF_ASSETS_NO_VENV=1 scripts/setup-assets.sh   (skip the OpenCV yardstick venv)
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
ASSETS="$REPO/.assets"
DL="$ASSETS/downloads"
mkdir -p "$DL"

OPENCV_DOC_VER="4.6.0+dfsg-12"
OPENCV_DOC_SHA="4b12681df35878207ac7097dc66184b2ae552e4bf4ddd2af04a0f03ed0b8682a"
IMAGEIO_FFMPEG_VER="0.6.0"
IMAGEIO_FFMPEG_WHL="imageio_ffmpeg-0.6.0-py3-none-manylinux2014_x86_64.whl"
IMAGEIO_FFMPEG_SHA="c7e46fcec401dd990405049d2e2f475e2b397779df2519b544b8aab515195282"
SKIMAGE_VER="0.25.2"
SKIMAGE_WHL="scikit_image-0.25.2-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl"
SKIMAGE_SHA="24cc986e1f4187a12aa319f777b36008764e856e5013666a4a83f8df083c2641"
OPENCV_PY_VER="5.1.0.95"
NUMPY_VER="2.4.6"

log() { echo "setup-assets: $*" >&2; }
die() { echo "setup-assets: error: $*" >&2; exit 1; }

check_sha() { # file expected
    local got
    got="$(sha256sum "$1" | cut -d' ' -f1)"
    [ "$got" = "$2" ] || die "sha256 of $1 is $got, expected $2 (pinned version changed upstream?)"
}

python_wheel() { # name version wheel-file -> downloads it into $DL (pinned platform/python)
    local name="$1" ver="$2" whl="$3"
    if [ ! -f "$DL/$whl" ]; then
        log "downloading $name==$ver"
        python3 -m pip download --no-deps --only-binary=:all: --platform manylinux2014_x86_64 \
            --python-version 3.11 -q -d "$DL" "$name==$ver"
    fi
    [ -f "$DL/$whl" ] || die "pip did not produce $DL/$whl"
}

# 1. Debian opencv-doc sample data.
if [ ! -f "$ASSETS/opencv-doc/.done" ]; then
    deb="$DL/opencv-doc_${OPENCV_DOC_VER}_all.deb"
    if [ ! -f "$deb" ]; then
        log "downloading opencv-doc $OPENCV_DOC_VER"
        command -v apt-get >/dev/null || die "apt-get not found (need Debian's opencv-doc)"
        (cd "$DL" && apt-get download "opencv-doc=$OPENCV_DOC_VER") ||
            { apt-get update -qq && (cd "$DL" && apt-get download "opencv-doc=$OPENCV_DOC_VER"); } ||
            die "apt-get download opencv-doc=$OPENCV_DOC_VER failed"
    fi
    check_sha "$deb" "$OPENCV_DOC_SHA"
    tmp="$(mktemp -d "$ASSETS/.opencv-doc.XXXXXX")"
    dpkg-deb -x "$deb" "$tmp"
    rm -rf "$ASSETS/opencv-doc"
    mkdir -p "$ASSETS/opencv-doc"
    cp -r "$tmp/usr/share/doc/opencv-doc/examples/data/." "$ASSETS/opencv-doc/"
    hand="$tmp/usr/share/doc/opencv-doc/opencv4/html/handSrc.jpg"
    [ -f "$hand" ] && cp "$hand" "$ASSETS/opencv-doc/handSrc.jpg"
    rm -rf "$tmp"
    # Debian ships some sample files gzip-compressed; unpack those the tests read.
    find "$ASSETS/opencv-doc" -name '*.gz' -exec gunzip -f {} +
    for f in graf1.png graf3.png H1to3p.xml tree.avi; do
        [ -f "$ASSETS/opencv-doc/$f" ] || die "opencv-doc is missing $f"
    done
    touch "$ASSETS/opencv-doc/.done"
fi

# 2. scikit-image photos.
if [ ! -f "$ASSETS/skimage/.done" ]; then
    python_wheel scikit-image "$SKIMAGE_VER" "$SKIMAGE_WHL"
    check_sha "$DL/$SKIMAGE_WHL" "$SKIMAGE_SHA"
    tmp="$(mktemp -d "$ASSETS/.skimage.XXXXXX")"
    python3 -m zipfile -e "$DL/$SKIMAGE_WHL" "$tmp"
    rm -rf "$ASSETS/skimage"
    mkdir -p "$ASSETS/skimage"
    find "$tmp/skimage/data" -maxdepth 1 -type f \
        \( -name '*.png' -o -name '*.jpg' -o -name '*.jpeg' \) -exec cp {} "$ASSETS/skimage/" \;
    rm -rf "$tmp"
    [ -n "$(ls "$ASSETS/skimage")" ] || die "no photos found in the scikit-image wheel"
    touch "$ASSETS/skimage/.done"
fi

# 3. Static ffmpeg.
if [ ! -x "$ASSETS/ffmpeg/ffmpeg" ]; then
    python_wheel imageio-ffmpeg "$IMAGEIO_FFMPEG_VER" "$IMAGEIO_FFMPEG_WHL"
    check_sha "$DL/$IMAGEIO_FFMPEG_WHL" "$IMAGEIO_FFMPEG_SHA"
    tmp="$(mktemp -d "$ASSETS/.ffmpeg.XXXXXX")"
    python3 -m zipfile -e "$DL/$IMAGEIO_FFMPEG_WHL" "$tmp"
    bin="$(find "$tmp/imageio_ffmpeg/binaries" -name 'ffmpeg-linux-x86_64*' -type f | head -n1)"
    [ -n "$bin" ] || die "no ffmpeg binary in $IMAGEIO_FFMPEG_WHL"
    mkdir -p "$ASSETS/ffmpeg"
    cp "$bin" "$ASSETS/ffmpeg/ffmpeg.tmp"
    chmod +x "$ASSETS/ffmpeg/ffmpeg.tmp"
    mv "$ASSETS/ffmpeg/ffmpeg.tmp" "$ASSETS/ffmpeg/ffmpeg"
    rm -rf "$tmp"
fi
"$ASSETS/ffmpeg/ffmpeg" -version >/dev/null || die "$ASSETS/ffmpeg/ffmpeg does not run"

# 4. OpenCV yardstick (Python venv; the product does not depend on it).
if [ -z "${MADIFF_ASSETS_NO_VENV:-}" ] && [ ! -f "$ASSETS/venv/.done" ]; then
    log "creating $ASSETS/venv with opencv-python-headless==$OPENCV_PY_VER numpy==$NUMPY_VER"
    python3 -m venv "$ASSETS/venv"
    "$ASSETS/venv/bin/python" -m pip install -q \
        "opencv-python-headless==$OPENCV_PY_VER" "numpy==$NUMPY_VER"
    "$ASSETS/venv/bin/python" -c 'import cv2, numpy; cv2.SIFT_create()' ||
        die "the yardstick venv cannot create cv2.SIFT"
    touch "$ASSETS/venv/.done"
fi

log "assets ready under $ASSETS"
