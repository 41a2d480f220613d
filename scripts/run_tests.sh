#!/usr/bin/env bash
# `make test`: the suite of every Blender given (4.5 5.3) at once, each into its own log, printed
# as it ends, in order; exits non-zero if any suite failed. On 2 cores the two suites side by side
# took about 13 to 16 minutes against 18.6 one after the other (2026-12-22): much of a test is one
# Python thread waiting on llvmpipe's or the CPU reference's work.
set -u
cd "$(dirname "$0")/.."
logs=$(mktemp -d)
trap 'rm -rf "$logs"' EXIT
start=$SECONDS
for v in "$@"; do
  ( ".venv-$v/bin/python" -m pytest tests ${PYTEST_ARGS:--q} > "$logs/$v.log" 2>&1; echo $? > "$logs/$v.rc" ) &
done
wait
status=0
for v in "$@"; do
  echo "== Blender $v"
  cat "$logs/$v.log"
  [ "$(cat "$logs/$v.rc")" = 0 ] || status=1
done
echo "== all suites in $(( (SECONDS - start) / 60 )) min $(( (SECONDS - start) % 60 )) s"
exit $status
