#!/bin/sh
# Build the sketch for a real ATmega328P (Arduino Uno by default) with Debian's Arduino toolchain, where
# arduino-cli cannot be downloaded: the same builder arduino-cli grew out of (arduino-builder), the
# official Arduino AVR core and its Wire library (arduino-core-avr), avr-gcc and avr-libc.
#
#   apt-get install arduino-core-avr arduino-builder universal-ctags
#   drivers/firmware/build-avr.sh [BUILD_DIR] [FQBN]      # FQBN default arduino:avr:uno
#
# Prints the builder's size report and leaves BUILD_DIR/softgrasp_tactile.ino.hex (upload with avrdude:
# avrdude -p m328p -c arduino -P /dev/ttyACM0 -b 115200 -U flash:w:BUILD_DIR/softgrasp_tactile.ino.hex).
# Exits non-zero if anything fails to compile or link, or if the sketch does not fit the chip.
#
# Two adaptations to Debian 12's packages, nothing else:
# - arduino-builder generates the sketch's function prototypes with `arduino-ctags`, which Debian does not
#   ship. A shim (written into BUILD_DIR) runs universal-ctags and rewrites its output into
#   arduino-ctags' conventions: `typeref:typename:T` -> `returntype:T`, and the line numbers two lower
#   (universal-ctags counts the builder's two leading `#line 1` directives, arduino-ctags does not).
# - The core's WString.cpp uses DECIMAL_DIG, which avr-gcc 5.4's <float.h> defines for C99 but not C++:
#   it is defined here to the compiler's own __DECIMAL_DIG__, the value <float.h> would give it.
set -eu

here=$(cd "$(dirname "$0")" && pwd)
build=${1:-${TMPDIR:-/tmp}/softgrasp-firmware-avr}
fqbn=${2:-arduino:avr:uno}
hardware=/usr/share/arduino/hardware

for tool in arduino-builder avr-g++ ctags; do
    command -v "$tool" >/dev/null 2>&1 || {
        echo "build-avr.sh: $tool not found (apt-get install arduino-core-avr arduino-builder universal-ctags)" >&2
        exit 2
    }
done
[ -d "$hardware/arduino/avr" ] || {
    echo "build-avr.sh: no Arduino AVR core in $hardware (apt-get install arduino-core-avr)" >&2
    exit 2
}

rm -rf "$build"
mkdir -p "$build/shim"
cat >"$build/shim/arduino-ctags" <<'EOF'
#!/bin/sh
ctags "$@" | awk -F'\t' 'BEGIN { OFS = "\t" }
{
    for (i = 1; i <= NF; i++) {
        if ($i ~ /^typeref:typename:/) sub(/^typeref:typename:/, "returntype:", $i)
        else if ($i ~ /^line:[0-9]+$/) $i = "line:" (substr($i, 6) - 2)
    }
    print
}'
EOF
chmod +x "$build/shim/arduino-ctags"

arduino-builder -compile \
    -hardware "$hardware" -tools /usr/bin \
    -fqbn "$fqbn" -build-path "$build" -warnings all \
    -prefs "tools.ctags.path=$build/shim" \
    -prefs 'tools.ctags.cmd.path={path}/arduino-ctags' \
    -prefs 'tools.ctags.pattern="{cmd.path}" -u --language-force=c++ -f - --c++-kinds=svpf --fields=KSTtzns --line-directives "{source_file}"' \
    -prefs 'preproc.macros.flags=-w -x c++ -E -CC' \
    -prefs 'compiler.cpp.extra_flags=-DDECIMAL_DIG=__DECIMAL_DIG__' \
    "$here/softgrasp_tactile/softgrasp_tactile.ino"

[ -s "$build/softgrasp_tactile.ino.hex" ] || {
    echo "build-avr.sh: no hex file in $build" >&2
    exit 1
}
