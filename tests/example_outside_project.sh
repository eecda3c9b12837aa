#!/usr/bin/env bash
# The installed C++ package works for an outside project: install this build into a staging
# prefix, configure and build examples/pendulum against it (find_package(hygipo), nothing from
# the source tree) and run it; the example exits non-zero unless it learned.
# Usage: example_outside_project.sh CMAKE BUILD_DIR SOURCE_DIR GENERATOR CXX_COMPILER EIGEN3_DIR
#          NLOHMANN_JSON_DIR
# The example gets the compiler and the Eigen and nlohmann_json configs this build used, so that
# both sides of the library boundary see the same Eigen.
set -euo pipefail
cmake_bin="$1" build="$2" src="$3" generator="$4" cxx="$5" eigen_dir="$6" json_dir="$7"
stage="$build/stage"
work="$build/example_outside_project"
rm -rf "$stage" "$work"

"$cmake_bin" --install "$build" --prefix "$stage" >/dev/null
# Only the public headers are installed (core/src's internal ones are not).
for h in interfaces.hpp autodiff_model.hpp experiment.hpp policy_file.hpp run_output.hpp; do
  [ -f "$stage/include/hygipo/$h" ] || { echo "missing installed header hygipo/$h"; exit 1; }
done
if find "$stage" -name update_stages.hpp -o -name subset_cholesky.hpp | grep -q .; then
  echo "internal headers were installed"; exit 1
fi

"$cmake_bin" -S "$src/examples/pendulum" -B "$work/build" -G "$generator" \
  -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_COMPILER="$cxx" \
  -DCMAKE_PREFIX_PATH="$stage" -DEigen3_DIR="$eigen_dir" -Dnlohmann_json_DIR="$json_dir" >/dev/null
found="$(sed -n 's/^hygipo_DIR:PATH=//p' "$work/build/CMakeCache.txt")"
[ "$found" = "$stage/lib/cmake/hygipo" ] || { echo "found hygipo at '$found', not in $stage"; exit 1; }
"$cmake_bin" --build "$work/build" >/dev/null
# The example compiled against the installed headers, not the checkout's.
if grep -rqs --include=build.ninja --include=flags.make -e "$src/core/include" \
    -e "$src/io/include" "$work/build"; then
  echo "the example was compiled against the source tree"; exit 1
fi

# The version file: 0.1 is what this tree provides, 0.2 (a possibly breaking 0.x) is refused.
mkdir -p "$work/version_check"
cat > "$work/version_check/CMakeLists.txt" <<'CMAKE'
cmake_minimum_required(VERSION 3.22)
project(version_check LANGUAGES CXX)
find_package(hygipo 0.2 QUIET)
if(hygipo_FOUND)
  message(FATAL_ERROR "find_package(hygipo 0.2) accepted version ${hygipo_VERSION}")
endif()
CMAKE
"$cmake_bin" -S "$work/version_check" -B "$work/version_check/build" -G "$generator" \
  -DCMAKE_CXX_COMPILER="$cxx" -DCMAKE_PREFIX_PATH="$stage" >/dev/null

OMP_NUM_THREADS=1 "$work/build/pendulum" --updates 10 --seed 1 --out "$work/out"
grep -q '"hygipo-policy"' "$work/out/policy.json" || { echo "no policy file written"; exit 1; }
[ "$(wc -l < "$work/out/metrics.csv")" -eq 12 ] || { echo "metrics.csv: expected header + 11 rows"; exit 1; }
echo "outside project: built against $stage and learned"
