#!/usr/bin/python3
"""Checks that the protocol v1 JSON Schema files agree with the C++ codec.

Runs the example generator (proto_schema_examples), which writes payloads with the codec's
verdict, then validates each payload against its schema and fails on any disagreement: a payload
the codec accepts must validate, one it rejects must not.

Two rules of the wire contract are not expressible in JSON Schema and are applied here as the
codec applies them, so that the comparison is about the schemas:
  - JSON text rules (docs/protocol.md): UTF-8, no duplicate keys, no NaN/Infinity literals, no
    lone surrogates; a text that breaks them is rejected before any schema applies;
  - integers are JSON integers: 1.0 is not an integer. JSON Schema since draft 6 calls 1.0 an
    integer, so this uses Draft 2020-12 with the integer type narrowed to Python ints.

Usage: check_schemas.py --schemas DIR --examples-exe EXE --work DIR
"""
import argparse
import collections
import json
import os
import subprocess
import sys

import jsonschema

SCHEMAS = ("meas", "cmd", "target", "state", "status", "checkpoint")
MIN_PER_VERDICT = 5  # each schema needs this many accepted and rejected examples


class TextRuleError(ValueError):
    pass


def _no_duplicates(pairs):
    obj = {}
    for key, value in pairs:
        if key in obj:
            raise TextRuleError("duplicate key %r" % key)
        obj[key] = value
    return obj


def _no_constants(name):
    raise TextRuleError("%s is not JSON" % name)


def _check_strings(value):
    if isinstance(value, str):
        value.encode("utf-8")  # raises on a lone surrogate
    elif isinstance(value, list):
        for v in value:
            _check_strings(v)
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_strings(k)
            _check_strings(v)


def load_payload(raw):
    """The payload as a Python value, or raises if it breaks the JSON text rules."""
    text = raw.decode("utf-8")  # strict: invalid UTF-8 raises
    if text.startswith("\ufeff"):  # RFC 8259 section 8.1: a parser may ignore a BOM
        text = text[1:]
    value = json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_no_constants)
    _check_strings(value)
    return value


def strict_validator_class():
    base = jsonschema.Draft202012Validator
    checker = base.TYPE_CHECKER.redefine(
        "integer", lambda _, v: isinstance(v, int) and not isinstance(v, bool))
    return jsonschema.validators.extend(base, type_checker=checker)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--schemas", required=True, help="directory of <name>.schema.json")
    ap.add_argument("--examples-exe", required=True, help="the proto_schema_examples program")
    ap.add_argument("--work", required=True, help="directory for the examples")
    args = ap.parse_args()

    os.makedirs(args.work, exist_ok=True)
    gen = subprocess.run([args.examples_exe, args.work], capture_output=True, text=True)
    sys.stdout.write(gen.stdout)
    sys.stderr.write(gen.stderr)
    if gen.returncode != 0:
        print("FAIL: the example generator exited with %d" % gen.returncode)
        return 1

    validator_class = strict_validator_class()
    validators = {}
    for name in SCHEMAS:
        path = os.path.join(args.schemas, name + ".schema.json")
        with open(path, encoding="utf-8") as f:
            schema = json.load(f)
        jsonschema.Draft202012Validator.check_schema(schema)
        validators[name] = validator_class(schema)

    counts = collections.Counter()
    disagreements = []
    with open(os.path.join(args.work, "examples.tsv"), encoding="utf-8") as f:
        for line_no, line in enumerate(f, 1):
            schema, verdict, reason, field, name, payload_hex = line.rstrip("\n").split("\t")
            raw = bytes.fromhex(payload_hex)
            try:
                value = load_payload(raw)
            except (ValueError, UnicodeError) as e:
                schema_ok, why = False, "text rules: %s" % e
            else:
                errors = sorted(validators[schema].iter_errors(value), key=lambda e: e.path)
                schema_ok = not errors
                why = "; ".join(
                    "%s: %s" % ("/".join(map(str, e.absolute_path)) or "(root)", e.message[:120])
                    for e in errors[:2]) or "valid"
            codec_ok = verdict == "accept"
            counts[(schema, verdict)] += 1
            if schema_ok != codec_ok:
                disagreements.append(
                    "line %d %s [%s]\n  payload: %r\n  codec:  %s %s %s\n  schema: %s" %
                    (line_no, schema, name, raw[:300], verdict, reason, field,
                     "accept" if schema_ok else "reject (%s)" % why))

    total = sum(counts.values())
    for name in SCHEMAS:
        print("%-7s accepted %5d  rejected %5d" %
              (name, counts[(name, "accept")], counts[(name, "reject")]))
    failed = False
    for name in SCHEMAS:
        for verdict in ("accept", "reject"):
            if counts[(name, verdict)] < MIN_PER_VERDICT:
                print("FAIL: only %d %sed examples for %s" % (counts[(name, verdict)], verdict,
                                                              name))
                failed = True
    for d in disagreements[:40]:
        print("DISAGREE " + d)
    if disagreements:
        print("FAIL: %d of %d examples: codec and schema disagree" % (len(disagreements), total))
        failed = True
    if not failed:
        print("OK: codec and schemas agree on all %d examples" % total)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
