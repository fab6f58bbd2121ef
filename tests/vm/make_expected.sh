#!/bin/sh
# Regenerates the expected outputs of the golden NXC programs from their C references and
# the compiled fixtures from the NXC sources. Run from the repository root:
#   sh tests/vm/make_expected.sh
# Fixtures: nbc 1.2.1.r4 (Debian 1.2.1.r4+dfsg-11), default options:
#   nbc -sm- -O=fixtures/X.rxe X.nxc   (and -Y=fixtures/tasks.sym for tasks.nxc)
# servo.nxc is the servo template as `nxtbal deploy --template servo --dry-run --out DIR` wrote
# it with the embedded seed config (NXTway-GS servo LQR gains).
set -e
cd "$(dirname "$0")"
for ref in *_ref.c; do
  name="${ref%_ref.c}"
  gcc -O0 -std=c99 -Wall -o "/tmp/${name}_ref" "$ref" -lm
  "/tmp/${name}_ref" > "${name}.expected"
done
for src in *.nxc; do  # echo.nxc, accel.nxc: the virtual brick's program tests
  nbc -sm- -O="fixtures/${src%.nxc}.rxe" "$src"
done
# The timing calibration program, as `nxtbal vm timing-program` compiles it.
nbc -sm- -O=fixtures/timing.rxe ../../data/nxc/timing.nxc
# The symbol files: the disassembler's names.
nbc -sm- -O=/tmp/tasks.rxe -Y=fixtures/tasks.sym tasks.nxc
# memmap.nxc's, for the DSOffset of its variable.
nbc -sm- -O=/tmp/memmap.rxe -Y=fixtures/memmap.sym memmap.nxc
