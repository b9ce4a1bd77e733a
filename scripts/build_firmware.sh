#!/usr/bin/env bash
# Builds the PMS bridge firmware core off the board (firmware/README.md):
#   host   build/firmware/pms_bridge_host  the firmware as a process on a pty (g++)
#   fuzz   build/firmware/fuzz_core        the fuzz / differential harness (g++, ASan+UBSan if present)
#   arm    build/firmware/arm/bridge_core.o  the core cross-compiled for the Due's Cortex-M3
#                                            (arm-none-eabi-g++, warnings as errors)
#   sketch build/firmware/arm/pms_bridge.o   the .ino's board layer, compile-checked for the M3
#                                            against declarations of the Due API (firmware/host/
#                                            arduino_stub: the Due's Arduino core is not packaged)
# With no argument: host and fuzz. Rebuilds only what is older than its sources. A missing
# compiler is reported in one line (exit 3), nothing else.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
src="$root/firmware"
out="$root/build/firmware"
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(host fuzz)
mkdir -p "$out"
core=("$src/pms_bridge/bridge_core.cpp" "$src/pms_bridge/bridge_core.h")
warn=(-Wall -Wextra -Wshadow -Wconversion -Wno-sign-conversion -Werror)

need() {  # need COMPILER DEBIAN_PACKAGE
  command -v "$1" > /dev/null 2>&1 || {
    echo "build_firmware: $1 not found; install the Debian package $2 (apt-get install $2)" >&2
    exit 3
  }
}

stale() {  # stale OUTPUT SOURCES...: true when OUTPUT is missing or older than any source
  local o=$1; shift
  [ -e "$o" ] || return 0
  for s in "$@"; do [ "$s" -nt "$o" ] && return 0; done
  return 1
}

# One build at a time (tests may start several); each output is renamed into place when done.
exec 9> "$out/.lock"
flock 9

for t in "${targets[@]}"; do
  case "$t" in
    host)
      need g++ g++
      o="$out/pms_bridge_host"
      if stale "$o" "${core[@]}" "$src/host/host_bridge.cpp" "$src/host/analog_bus.h" "$0"; then
        g++ -std=c++11 -O2 "${warn[@]}" -o "$o.tmp" "$src/pms_bridge/bridge_core.cpp" "$src/host/host_bridge.cpp"
        mv "$o.tmp" "$o"
      fi
      echo "$o";;
    fuzz)
      need g++ g++
      o="$out/fuzz_core"
      if stale "$o" "${core[@]}" "$src/host/fuzz_core.cpp" "$0"; then
        san=()
        if echo 'int main(){return 0;}' | g++ -x c++ -fsanitize=address,undefined -o "$out/.san_probe" - 2> /dev/null; then
          san=(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
        fi
        rm -f "$out/.san_probe"
        g++ -std=c++11 -O1 -g "${warn[@]}" "${san[@]}" -o "$o.tmp" "$src/pms_bridge/bridge_core.cpp" "$src/host/fuzz_core.cpp"
        mv "$o.tmp" "$o"
      fi
      echo "$o";;
    arm)
      need arm-none-eabi-g++ gcc-arm-none-eabi
      mkdir -p "$out/arm"
      o="$out/arm/bridge_core.o"
      if stale "$o" "${core[@]}" "$0"; then
        # The Due's Arduino core builds with -std=gnu++11 -mcpu=cortex-m3 -mthumb -Os; so does this.
        arm-none-eabi-g++ -std=gnu++11 -mcpu=cortex-m3 -mthumb -Os -ffunction-sections -fdata-sections \
          -fno-exceptions -fno-rtti -fno-threadsafe-statics "${warn[@]}" -Wdouble-promotion \
          -c "$src/pms_bridge/bridge_core.cpp" -o "$o.tmp"
        mv "$o.tmp" "$o"
      fi
      echo "$o";;
    sketch)
      need arm-none-eabi-g++ gcc-arm-none-eabi
      mkdir -p "$out/arm"
      o="$out/arm/pms_bridge.o"
      if stale "$o" "${core[@]}" "$src/pms_bridge/pms_bridge.ino" "$src/host/arduino_stub/Arduino.h" "$0"; then
        arm-none-eabi-g++ -std=gnu++11 -mcpu=cortex-m3 -mthumb -Os -fno-exceptions -fno-rtti \
          -fno-threadsafe-statics -Wall -Wextra -Werror -I "$src/host/arduino_stub" -I "$src/pms_bridge" \
          -x c++ -c "$src/pms_bridge/pms_bridge.ino" -o "$o.tmp"
        mv "$o.tmp" "$o"
      fi
      echo "$o";;
    *)
      echo "build_firmware: unknown target '$t' (host, fuzz, arm, sketch)" >&2
      exit 2;;
  esac
done
