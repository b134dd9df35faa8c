#!/usr/bin/env bash
# The renderer's gallery in the README (docs/figures/renderer/): six fixed views, each
# rendered by the crossvs-sim binary given (default target/release/crossvs-sim) with
# every camera effect on, downscaled 2x; a random sample of the data set with every
# realism feature drawn per image; one view through the H.264 path at 1.5 Mbit/s.
#   scripts/render-gallery.sh [--sim BIN] [--tag after] [--photos DIR]
# A `--tag before` run with a binary built from an older commit gives the before column
# (the README names the commit). Needs Debian's python3-pil (/usr/bin/python3) for the sheet.
set -euo pipefail
cd "$(dirname "$0")/.."
sim=target/release/crossvs-sim
tag=after
photos=${CROSSVS_PHOTOS:-}
while [ $# -gt 0 ]; do
    case "$1" in
    --sim) sim=$2; shift 2 ;;
    --tag) tag=$2; shift 2 ;;
    --photos) photos=$2; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
    esac
done
out=docs/figures/renderer
mkdir -p "$out"
effects=()
if [ "$tag" != before ]; then effects=(--camera-effects); fi
# car distance azimuth elevation seed
views=("hatchback 6 30 15 3" "van 8 135 20 5" "pickup 5 280 10 8"
    "suv_large 12 200 25 11" "coupe 4.5 60 8 13" "estate 9 0 30 17")
for v in "${views[@]}"; do
    read -r car d az el seed <<<"$v"
    "$sim" render --car "$car" --distance-m "$d" --azimuth-deg "$az" --elevation-deg "$el" \
        --seed "$seed" "${effects[@]}" --downscale 2 --out "$out/${tag}_${car}.png" >/dev/null
done
[ "$tag" = before ] && exit 0
"$sim" render --car hatchback --distance-m 6 --azimuth-deg 30 --elevation-deg 15 --seed 3 \
    --camera-effects --h264-kbps 1500 --out "$out/h264_hatchback.png" >/dev/null
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
photo_args=()
if [ -n "$photos" ]; then photo_args=(--photos "$photos"); fi
"$sim" dataset --out "$tmp/ds" --train 8 --val 0 --test 0 --seed 26 --jobs 2 \
    --realism random "${photo_args[@]}" >/dev/null
/usr/bin/python3 - "$tmp/ds/train/images" "$out/dataset_sample.jpg" <<'PY'
import sys, pathlib
from PIL import Image
files = sorted(pathlib.Path(sys.argv[1]).glob("*.png"))[:8]
w, h = 428, 240
sheet = Image.new("RGB", (2 * w, 4 * h))
for k, f in enumerate(files):
    sheet.paste(Image.open(f).convert("RGB").resize((w, h), Image.LANCZOS), ((k % 2) * w, (k // 2) * h))
sheet.save(sys.argv[2], quality=85)
PY
echo "wrote $out"
