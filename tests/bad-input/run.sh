#!/bin/bash
# Runs every input of cases.txt (ID|description|bench arguments) with the release binary from
# the folder f/ and writes OUTDIR/summary.tsv (id, exit code, panic?, first lines of stderr) and
# OUTDIR/ID.{out,err}. The table in docs/bad-input.md was made with it.
# Usage: tests/bad-input/run.sh OUTDIR [ID-regex]     (build first: cargo build --release -p bench)
# W11 (1.6e9 sweep combinations) ran out of memory before the fix: run it under `ulimit -v`.
here=$(cd "$(dirname "$0")" && pwd)
BIN=${BIN:-$here/../../target/release/bench}
OUT=$(mkdir -p "$1" && cd "$1" && pwd); FILTER=${2:-.}
export RUNS=$(mktemp -d)
cd "$here/f"
: > "$OUT/summary.tsv"
while IFS='|' read -r id desc cmd; do
  [[ "$id" =~ $FILTER ]] || continue
  t=60; [[ $id == V* || $id == L* ]] && t=6; [[ $id == P* ]] && t=20
  args=$cmd
  if [[ $cmd == run* && $cmd != *"--out"* ]]; then args="$cmd --out $RUNS/$id"; fi
  eval "RUST_BACKTRACE=1 timeout -s INT $t $BIN $args" > "$OUT/$id.out" 2> "$OUT/$id.err" < /dev/null
  rc=$?
  p=no; grep -q "panicked at\|stack backtrace" "$OUT/$id.err" && p=PANIC
  first=$(grep -v "^\s*$" "$OUT/$id.err" | grep -v "INFO\|WARN" | head -3 | tr '\n' ' ' | cut -c1-300)
  printf '%s\t%s\t%s\t%s\n' "$id" "$rc" "$p" "$first" >> "$OUT/summary.tsv"
done < "$here/cases.txt"
rm -rf "$RUNS"
