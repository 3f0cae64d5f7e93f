#!/usr/bin/env bash
# Instructions per 640x480 frame, kinectd's chain against libfreenect's, in one run.
# Counts come from valgrind's callgrind, so they do not depend on the machine's load (this
# workplace's clock is noisy). libfreenect is Debian's 0.5.3 running on kinectd's libusb
# stand-in, fed a real depth frame and a real Bayer mosaic (tests/data). Each side is
# measured at two frame counts and differenced, so start-up work cancels out. Valgrind's CPU
# has no AVX-512, so kinectd runs its AVX2 kernels here (the portable ones without AVX2).
#
#   scripts/bench-instructions.sh      # needs valgrind, gcc, libfreenect-dev
set -euo pipefail
cd "$(dirname "$0")/.."
work=${TMPDIR:-/tmp}/kinectd-bench-instructions
rm -rf "$work" && mkdir -p "$work"

cargo build --release --quiet
cargo build --release --quiet --manifest-path usbshim/Cargo.toml
gcc -O2 -o "$work/lf_harness" usbshim/tests/lf_harness.c -lfreenect
shim=$PWD/usbshim/target/release/libkinectd_usbshim.so

# Total instructions of the hottest libfreenect function in one run.
lf_top() {
    callgrind_annotate "$1" | grep 'libfreenect.so' | head -1 | awk '{gsub(",", "", $1); print $1}'
}
run_lf() { # mode frames
    mkdir -p "$work/out-$1-$2"
    KINECTD_SHIM_DEPTH_FILES=$PWD/tests/data/openiss-d-1513096835.219278-2320228015.pgm \
    KINECTD_SHIM_BAYER_FILE=$PWD/tests/data/libfreenect-2010-bayer-grbg-640x480.raw \
    LD_PRELOAD=$shim valgrind --tool=callgrind --callgrind-out-file="$work/lf-$1-$2.out" \
        "$work/lf_harness" "$work/out-$1-$2" "$2" "$1" camera >/dev/null 2>&1
    lf_top "$work/lf-$1-$2.out"
}
reg=$(( ($(run_lf registered 15) - $(run_lf registered 5)) / 10 ))
rgb=$(( ($(run_lf rgb 15) - $(run_lf rgb 5)) / 10 ))

run_kd() { # iterations → total instructions of the chain stage run
    valgrind --tool=callgrind --callgrind-out-file="$work/kd-$1.out" \
        target/release/kinectd bench --iterations "$1" --only "chain (bilinear" >/dev/null 2>&1
    callgrind_annotate "$work/kd-$1.out" | awk '/PROGRAM TOTALS/ {gsub(",", "", $1); print $1}'
}
# bench runs max(iterations, 5) timed plus clamp(iterations, 3, 50) warm-up passes:
# 5 → 10 chain runs, 15 → 30.
kd=$(( ($(run_kd 15) - $(run_kd 5)) / 20 ))

printf 'instructions per frame (callgrind)\n'
printf '  libfreenect DEPTH_REGISTERED (unpack + mm + registration)  %12d\n' "$reg"
printf '  libfreenect VIDEO_RGB demosaic                              %12d\n' "$rgb"
printf '  libfreenect chain                                           %12d\n' "$((reg + rgb))"
printf '  kinectd chain (unpack, metres, demosaic, registration, colour, cloud) %d\n' "$kd"
awk -v a="$((reg + rgb))" -v b="$kd" 'BEGIN { printf "  kinectd / libfreenect: %.2f\n", b / a }'
