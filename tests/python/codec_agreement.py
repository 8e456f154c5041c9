#!/usr/bin/python3
"""Protocol agreement of python/aemc_plant's decoder with the C++ codec (ctest label unit).

Runs the C++ example generator (tests/proto/schema_examples.cpp, the proto_schema_examples
program: hand-written cases and every single mutation of valid messages, each written with the
C++ codec's verdict, decoded for ny = nu = 2 and the default limits), decodes every meas and
cmd example with aemc_plant.codec under the same limits and fails on any difference in the
verdict or in the rejection reason; the field is compared too, except for the rejections the
C++ parser makes while parsing (duplicate keys, numbers that overflow double), which the
Python decoder reports for the payload as a whole. The generator leaves out the rejections
that depend on the plant's sizes; the unit tests (buffer_test.py) cover those.
Also checks that each encoded measurement decodes back to itself.

Usage: codec_agreement.py --examples-exe EXE --work DIR
"""
import argparse
import collections
import os
import subprocess
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "python"))
from aemc_plant import codec  # noqa: E402

MIN_EXAMPLES = 1000  # per message: the generator writes about 2000 cmd and 1300 meas ones


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples-exe", required=True)
    ap.add_argument("--work", required=True)
    args = ap.parse_args()
    os.makedirs(args.work, exist_ok=True)
    gen = subprocess.run([args.examples_exe, args.work], capture_output=True, text=True)
    sys.stdout.write(gen.stdout)
    if gen.returncode != 0:
        print("FAIL: the example generator exited with %d: %s" % (gen.returncode, gen.stderr))
        return 1
    limits = codec.Limits(ny=2, nu=2)  # example_limits() in schema_examples.cpp
    counts = collections.Counter()
    diffs = []
    with open(os.path.join(args.work, "examples.tsv"), encoding="utf-8") as f:
        for line_no, line in enumerate(f, 1):
            schema, verdict, reason, field, name, payload_hex = line.rstrip("\n").split("\t")
            if schema not in ("meas", "cmd"):
                continue
            raw = bytes.fromhex(payload_hex)
            decode = codec.decode_meas if schema == "meas" else codec.decode_cmd
            msg, rej = decode(raw, limits)
            counts[(schema, verdict)] += 1
            if rej is None:
                ok = verdict == "accept"
                if ok and schema == "meas":
                    back, err = codec.decode_meas(codec.encode_meas(msg).encode(), limits)
                    ok = err is None and all(getattr(back, k) == getattr(msg, k)
                                             for k in codec.Meas.__slots__)
                mine = "accept"
            else:
                mine = "reject %s %s" % (rej.reason, rej.field or "-")
                ok = verdict == "reject" and rej.reason == reason and (
                    rej.field == ("" if field == "-" else field) or rej.field == "")
            if not ok:
                diffs.append("line %d %s [%s] %r\n  C++: %s %s %s\n  Python: %s" %
                             (line_no, schema, name, raw[:200], verdict, reason, field, mine))
    for schema in ("meas", "cmd"):
        print("%-5s accepted %5d  rejected %5d" % (schema, counts[(schema, "accept")],
                                                   counts[(schema, "reject")]))
    failed = False
    for schema in ("meas", "cmd"):
        n = counts[(schema, "accept")] + counts[(schema, "reject")]
        if n < MIN_EXAMPLES or not counts[(schema, "accept")] or not counts[(schema, "reject")]:
            print("FAIL: only %d %s examples" % (n, schema))
            failed = True
    for d in diffs[:40]:
        print("DIFFER " + d)
    if diffs:
        print("FAIL: %d examples: the Python decoder and the C++ codec differ" % len(diffs))
        failed = True
    if not failed:
        print("OK: the Python decoder agrees with the C++ codec on all %d meas and cmd examples"
              % sum(counts.values()))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
