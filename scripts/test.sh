#!/usr/bin/env bash
# Set up everything the tests need on a fresh machine, then run the whole suite, then replay the
# shipped preset regressions a second time with AVX-512 dispatch off in numpy and OpenCV.
# Debian's chromium drives the browser tests (Playwright never downloads a browser here), Debian's
# postgresql the tuning tests' database server.
#
# Why the second pass: numpy and OpenCV pick SIMD kernels per CPU, AVX-512 ones differ from the
# AVX2 ones in the last bits, and a closed loop can turn a last-bit difference into another
# trajectory. The second pass runs the AVX2 kernels on any x86 CPU (on one without AVX-512 they
# are what ran in the first pass too) and also replays every entry under 5 negligible
# perturbations (`isp-studio check --perturb 5`), so a regression that holds on one CPU's bits
# only fails here, not on a user's machine. The exit code is 0 only if every pass succeeds.
# Arguments go to pytest (the first pass). tests/test_user_path.py and then the second pass run
# beside it, in the background, and are folded into the last line; ruff (lint and format) and
# mypy (--strict over isp_studio/isp/, the pure library) run first and count as one more check.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_install() {  # apt_install PACKAGE: install a missing Debian package (root), or say how
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq
        apt-get install -y -qq "$1" >/dev/null
    else
        echo "scripts/test.sh: Debian's $1 is missing: sudo apt-get install $1" >&2
        exit 2
    fi
}

command -v chromium >/dev/null 2>&1 || apt_install chromium
# tests/test_tune.py starts a real PostgreSQL server (as the postgres user) for the studies that
# workers on several machines would share.
compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null || apt_install postgresql

bash scripts/setup.sh --test

started=$SECONDS
log=$(mktemp)
regressions_log=$(mktemp)
user_path_log=$(mktemp)
side_tmp=$(mktemp -d)
color=()
[ -t 1 ] && color=(--color=yes)

# The regression pass's environment (its own only: the main pass keeps this CPU's kernels).
# numpy >= 2.4 names its x86 feature groups; naming one the CPU lacks is accepted silently.
npy_off="X86_V4 AVX512_ICL AVX512_SPR"
# OpenCV's names (`cv2.getCPUFeaturesLine()` shows the dispatched ones). OpenCV prints a note for
# every name this CPU lacks, so only the ones it has are passed; an unknown name is a bug here.
opencv_avx512="AVX512F AVX512CD AVX512BW AVX512DQ AVX512VL AVX512IFMA AVX512VBMI AVX512VBMI2"
opencv_avx512+=" AVX512VNNI AVX512BITALG AVX512VPOPCNTDQ AVX512-COMMON AVX512-SKX AVX512-CLX"
opencv_avx512+=" AVX512-CNL AVX512-ICL AVX512-KNL AVX512-KNM"
notes=$(OPENCV_CPU_DISABLE="${opencv_avx512// /,}" .venv/bin/python -c "import cv2" 2>&1 >/dev/null)
if grep -q "unknown CPU feature" <<<"$notes"; then
    echo "scripts/test.sh: OpenCV does not know a feature name: $notes" >&2
    exit 2
fi
present=()
for name in $opencv_avx512; do
    grep -qF "'$name'" <<<"$notes" || present+=("$name")
done
opencv_off=$(IFS=,; echo "${present[*]}")
# The shipped presets only: an empty user presets folder, whatever this machine's user saved.
mkdir "$side_tmp/no_user_presets"

# Beside the main pass, one after the other in one background job (the main pass is mostly one
# process: this uses the other core, and the whole command takes minutes less):
# - the user's path (tests/test_user_path.py: build the wheel, install it into a fresh venv, use
#   it from outside the checkout), in a pytest of its own;
# - the shipped regressions again without AVX-512 and with 5 perturbed replays each, in one
#   worker process (its results do not depend on the load; `--workers 1` leaves a core to the
#   main pass).
# Both are reported after the main pass.
(
    status=0
    .venv/bin/python -m pytest -q -p no:cacheprovider --basetemp="$side_tmp/pytest" \
        tests/test_user_path.py >"$user_path_log" 2>&1 || status=$?
    echo "$status" >"$side_tmp/user_path.rc"
    status=0
    env NPY_DISABLE_CPU_FEATURES="$npy_off" OPENCV_CPU_DISABLE="$opencv_off" \
        ISP_STUDIO_PRESETS_DIR="$side_tmp/no_user_presets" \
        .venv/bin/isp-studio check --perturb 5 --workers 1 --no-progress \
        >"$regressions_log" 2>&1 || status=$?
    echo "$status" >"$side_tmp/regressions.rc"
) &
side_pid=$!
cleanup() {
    pkill -P "$side_pid" 2>/dev/null || true
    kill "$side_pid" 2>/dev/null || true
    rm -rf "$log" "$regressions_log" "$user_path_log" "$side_tmp"
}
trap cleanup EXIT

# The house style first (seconds): ruff's lint rules and formatting over the code, and mypy's
# strict mode over the pure library (its settings: [tool.mypy] in pyproject.toml).
lint=0
code=(isp_studio tests benchmarks)
.venv/bin/ruff check --quiet "${code[@]}" || lint=1
.venv/bin/ruff format --check --quiet "${code[@]}" || lint=1
.venv/bin/mypy --strict --no-error-summary isp_studio/isp || lint=1
[ "$lint" -eq 0 ] &&
    echo "scripts/test.sh: ruff check, ruff format --check and mypy --strict isp_studio/isp: clean"

suite=0
.venv/bin/python -m pytest "${color[@]}" --durations=20 --ignore=tests/test_user_path.py "$@" |
    tee "$log" || suite=$?  # pipefail: pytest's
wait "$side_pid" || true
user_path=$(cat "$side_tmp/user_path.rc" 2>/dev/null || echo 1)
regressions=$(cat "$side_tmp/regressions.rc" 2>/dev/null || echo 1)
echo
echo "scripts/test.sh: the user's path (tests/test_user_path.py), run beside the main pass"
cat "$user_path_log"
echo
echo "scripts/test.sh: shipped regressions again, run beside the main pass: numpy without" \
    "$npy_off, OpenCV without ${opencv_off:-AVX-512 (this CPU has none)}, 5 perturbed replays each"
cat "$regressions_log"

# One last line for both passes: "N passed, M failed in T s (...)"; errors count as failed.
count() {  # count WORD FILE: the number before WORD in the file's last summary line
    sed 's/\x1b\[[0-9;]*m//g' "$2" | grep -E '[0-9]+ (passed|failed)' | tail -n 1 |
        grep -oE "[0-9]+ $1" | grep -oE '^[0-9]+' || echo 0
}
p_passed=$(count passed "$log")
p_failed=$(( $(count failed "$log") + $(count errors? "$log") ))
u_passed=$(count passed "$user_path_log")
u_failed=$(( $(count failed "$user_path_log") + $(count errors? "$user_path_log") ))
r_passed=$(count passed "$regressions_log")
r_failed=$(count failed "$regressions_log")
if [ "$suite" -ne 0 ] && [ "$p_failed" -eq 0 ]; then p_failed=1; fi  # e.g. interrupted
if [ "$user_path" -ne 0 ] && [ "$u_failed" -eq 0 ]; then u_failed=1; fi
if [ "$regressions" -ne 0 ] && [ "$r_failed" -eq 0 ]; then r_failed=1; fi
passed=$((p_passed + u_passed + r_passed + 1 - lint))
failed=$((p_failed + u_failed + r_failed + lint))
echo "$passed passed, $failed failed in $((SECONDS - started)) s" \
    "(ruff and mypy: $([ "$lint" -eq 0 ] && echo clean || echo "NOT clean"); pytest: $p_passed passed," \
    "$p_failed failed; the user's path: $u_passed passed, $u_failed failed; shipped regressions" \
    "without AVX-512, 5 perturbations: $r_passed passed, $r_failed failed)"
if [ "$suite" -ne 0 ] || [ "$user_path" -ne 0 ] || [ "$regressions" -ne 0 ] || [ "$lint" -ne 0 ]
then
    exit 1
fi
