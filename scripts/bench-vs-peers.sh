#!/usr/bin/env bash
# Runs kinectd's per-stage benchmarks, OpenCV's (the peer scripts in ../shared/peers) and
# libfreenect's conversions in the same run on the same machine, one thread each, and prints
# the ratios.
#
#   scripts/bench-vs-peers.sh            # needs python3 + pip (installs numpy, opencv-python-headless),
#                                        # gcc, libfreenect-dev and perf for the libfreenect part
#   KINECTD_PEERS=/path/to/peers scripts/bench-vs-peers.sh
#
# libfreenect (Debian's 0.5.3, unmodified) runs on kinectd's libusb stand-in (usbshim), fed a
# real depth frame and a real Bayer mosaic from tests/data. Its conversions are not exported,
# so their cost is the difference in CPU time (perf task-clock) between a run asking for
# registered depth + demosaiced RGB (unpack, mm, registration, demosaic) and one asking for
# packed depth + Bayer (no conversion), each at 30 and 150 frames so start-up cancels;
# median of three.
set -euo pipefail
cd "$(dirname "$0")/.."
peers=${KINECTD_PEERS:-../shared/peers}
out=${TMPDIR:-/tmp}/kinectd-bench-vs-peers
mkdir -p "$out"
export KPEERS_DATA=${KPEERS_DATA:-$out/data}

python3 -m pip install --quiet numpy opencv-python-headless
python3 "$peers/synth.py" >/dev/null
cargo build --release --quiet

target/release/kinectd bench --iterations "${ITERATIONS:-1000}" | tee "$out/kinectd.txt"
OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python3 "$peers/bench_opencv.py" 1 | tee "$out/opencv.txt"

# libfreenect's whole chain, ms per frame (empty if libfreenect-dev or perf is missing).
libfreenect_chain() {
    command -v perf >/dev/null && [ -f /usr/include/libfreenect.h ] || return 0
    cargo build --release --quiet --manifest-path usbshim/Cargo.toml
    gcc -O2 -o "$out/lf_harness" usbshim/tests/lf_harness.c -lfreenect
    cpu_ms() { # mode frames → CPU ms of one run
        KINECTD_SHIM_DEPTH_FILES=$PWD/tests/data/openiss-d-1513096835.219278-2320228015.pgm \
        KINECTD_SHIM_BAYER_FILE=$PWD/tests/data/libfreenect-2010-bayer-grbg-640x480.raw \
        LD_PRELOAD=$PWD/usbshim/target/release/libkinectd_usbshim.so \
            perf stat -x, -e task-clock "$out/lf_harness" - "$2" "$1" camera 2>&1 >/dev/null |
            awk -F, '/task-clock/ {print $1}'
    }
    for _ in 1 2 3; do
        echo "$(cpu_ms packed 30) $(cpu_ms packed 150) $(cpu_ms chain 30) $(cpu_ms chain 150)"
    done | awk '{print ((($4 - $3) - ($2 - $1)) / 120)}' | sort -g | sed -n 2p
}
echo "libfreenect 0.5.3 on the libusb stand-in (about 40 s)..."
lf_ms=$(libfreenect_chain)

python3 - "$out/kinectd.txt" "$out/opencv.txt" "${lf_ms:-}" <<'PY'
import re, sys
def medians(path):
    m = {}
    for line in open(path):
        r = re.match(r"RESULT (.+?)\s+median\s+([0-9.]+) ms", line)
        if r:
            m[r.group(1).strip()] = float(r.group(2))
    return m
k, cv = medians(sys.argv[1]), medians(sys.argv[2])
pairs = [
    ("kinectd raw -> metres (LUT)", "cv2.LUT u16 raw -> f32 m (65536-entry) [1t]"),
    ("kinectd demosaic GRBG bilinear", "cv2.cvtColor BayerGRBG2RGB [1t]"),
    ("kinectd demosaic GRBG Malvar-He-Cutler", "cv2.cvtColor BayerGRBG2RGB_EA [1t]"),
    ("kinectd register depth -> RGB (z-buffer)", "cv2.registerDepth f32 m, RGB dist coeffs [1t]"),
    ("kinectd organized point cloud xyz+rgba", "cv2.depthTo3d f32 m -> HxWx4 f32 [1t]"),
]
print("\nstage (same run, one thread)                     kinectd ms   OpenCV ms   OpenCV/kinectd")
for a, b in pairs:
    if a in k and b in cv:
        print(f"{a[8:]:<48} {k[a]:9.3f}   {cv[b]:9.3f}   {cv[b]/k[a]:6.2f}x")
chain = "kinectd chain (bilinear demosaic)"
steps = ["cv2.LUT u16 raw -> f32 m (65536-entry) [1t]", "cv2.cvtColor BayerGRBG2RGB [1t]",
         "cv2.registerDepth f32 m, RGB dist coeffs [1t]", "cv2.depthTo3d f32 m -> HxWx4 f32 [1t]"]
if chain in k and all(s in cv for s in steps):
    total = sum(cv[s] for s in steps)
    print(f"{'whole chain vs OpenCV LUT+demosaic+register+depthTo3d':<48} {k[chain]:9.3f}   {total:9.3f}   {total/k[chain]:6.2f}x")
tables = "kinectd chain, device tables (bilinear demosaic)"
exact = "kinectd register+colour+cloud, one pass"
table_pass = "kinectd register+colour+cloud, device tables"
exact_pass = next((n for n in k if n.startswith(exact)), None)
if table_pass in k and exact_pass:
    print(f"{'registration pass: device tables vs exact pinhole':<48} {k[table_pass]:9.3f}   {k[exact_pass]:9.3f}   (kinectd both; with occlusion)")
if chain in k and len(sys.argv) > 3 and sys.argv[3]:
    lf = float(sys.argv[3])
    print(f"{'whole chain vs libfreenect 0.5.3 (registered+RGB)':<48} {k[chain]:9.3f}   {lf:9.3f}   {lf/k[chain]:6.2f}x")
    if tables in k:
        print(f"{'chain with device tables vs libfreenect 0.5.3':<48} {k[tables]:9.3f}   {lf:9.3f}   {lf/k[tables]:6.2f}x")
    print("(libfreenect's chain: unpack, mm, table registration, demosaic; kinectd's also colours")
    print(" every depth pixel, hides occluded points and builds the cloud; the exact pass")
    print(" undistorts through the calibration's lens model)")
elif chain in k:
    print("(libfreenect not timed: needs gcc, libfreenect-dev and perf)")
PY
