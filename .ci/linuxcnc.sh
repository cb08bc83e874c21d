#!/usr/bin/env bash
# Every example's G-code through LinuxCNC's own interpreter (rs274, standalone: it prints
# the canonical machine calls), then .ci/check_moves.rs on what it made of each program:
# the interpreter's moves are the program's, rapids stay above the part, cuts stay in the
# panel and above the design, and a dense brute-force drop (ten points per machine step
# along every cutting move of the spiral, a seeded 5 % of the moves of the others) finds
# nothing more than 1 µm under the design, print rounding allowed explicitly.
#
# The interpreter needs a tool table and a parameter (.var) file; without -t / -v it
# reads and writes LinuxCNC's sample configuration, so each run gets its own under
# target/ci-linuxcnc, and HOME points there for the tool table's memory map.
set -euo pipefail
OUT=${1:?usage: linuxcnc.sh OUT_DIR}
if ! command -v rs274 >/dev/null 2>&1; then
  mkdir -p target/ci-apt/partial
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    -o Dir::Cache::archives="$PWD/target/ci-apt" linuxcnc-uspace >/dev/null
fi
echo "interpreter: $(dpkg-query -W -f='${Package} ${Version}' linuxcnc-uspace)"
WORK=target/ci-linuxcnc
rm -rf "$WORK"
mkdir -p "$WORK/home"
printf 'T1 P1 D0 ;glint programs change no tool\n' > "$WORK/tool.tbl"
cargo build --release --quiet --example check_moves
n=0
for gcode in "$OUT"/*/*/*.gcode; do
  tile_dir=$(dirname "$gcode")
  project=$(basename "$(dirname "$tile_dir")")
  tile=$(basename "$tile_dir")
  base="$WORK/$project-$tile"
  : > "$base.var"
  if ! HOME="$PWD/$WORK/home" rs274 -t "$WORK/tool.tbl" -v "$base.var" -g "$gcode" "$base.canon" \
      > "$base.log" 2>&1 || grep -qv '^executing$' "$base.log"; then
    echo "FAILED $project/$tile: the interpreter reported:"
    cat "$base.log"
    exit 1
  fi
  sample=0.05
  [ "$project" = spiral ] && sample=1
  target/release/examples/check_moves "projects/$project.toml" "$tile_dir" "$base.canon" --sample "$sample"
  n=$((n + 1))
done
[ "$n" -ge 6 ] || { echo "FAILED: expected every example's G-code, found $n"; exit 1; }
# A panel's one program (out/<project>/panel.gcode): the interpreter must read it without an
# error. Its moves are the tiles' own moves shifted in X/Y (tests/panel.rs checks them
# against every tile's surface); the dense check above runs per tile.
for gcode in "$OUT"/*/panel.gcode; do
  [ -f "$gcode" ] || continue
  project=$(basename "$(dirname "$gcode")")
  base="$WORK/$project-panel"
  : > "$base.var"
  if ! HOME="$PWD/$WORK/home" rs274 -t "$WORK/tool.tbl" -v "$base.var" -g "$gcode" "$base.canon" \
      > "$base.log" 2>&1 || grep -qv '^executing$' "$base.log"; then
    echo "FAILED $project/panel.gcode: the interpreter reported:"
    cat "$base.log"
    exit 1
  fi
  echo "ok $project/panel.gcode: $(grep -c . "$base.canon") canonical calls, no interpreter error"
done
echo "LinuxCNC: $n programs interpreted without an error, every check passed"
