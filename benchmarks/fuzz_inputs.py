"""Fuzz the configuration reader and ``--set`` with >= 10^5 inputs; count outcomes by kind.

Four kinds of input, from one seeded generator (a run repeats exactly):

* ``mutated``: configs/default.yaml with 1-8 random byte flips, deletions, insertions
  or YAML tokens spliced in (most inputs stay close to a real configuration);
* ``tokens``: documents of YAML tokens, real keys and odd scalars at random;
* ``bytes``: random bytes;
* ``set``: ``--set`` lists of real keys with odd values, and random strings.

Every input goes through :func:`rt_ctrl.config.config_from_bytes` or
:func:`rt_ctrl.config.apply_overrides`. The outcome is ``accepted`` (a valid Config),
``refused`` (a one-line ConfigError) or ``escaped`` (anything else: a bug, printed).
Exit status 1 if anything escaped.

    python benchmarks/fuzz_inputs.py [--n 100000] [--seed 1]
"""

from __future__ import annotations

import argparse
import collections
import random
import sys
import time
from importlib import resources

from rt_ctrl.config import Config, apply_overrides, config_from_bytes, describe_fields
from rt_ctrl.errors import ConfigError

KEYS = [k for k, _doc, _default in describe_fields()]
SECTIONS = sorted({k.split(".")[0] for k in KEYS})
ODD = [
    "0", "-1", "1e3", "5e-5", "-2E+4", ".5", "-.5", "1.", "0x1F", "0o17", "0b101", "1_000",
    "1:30", ".inf", "-.inf", ".nan", "1e999", "9" * 400, "9" * 5000, "0x" + "f" * 3000,
    "yes", "~", "''", "[]", "{}", "[1, [2, [3]]]", "{a: {b: 1}}", "2001-02-30", "2001-12-14",
    "!!binary aGVsbG8=", "!!binary x", "!!python/object:os.system", "!!set {a}", "&a 1",
    "*a", "<<: {a: 1}", "|\n  text", "'\\x00'", '"\\x00"', '"\\uD800"', "\t", "\x00", "\x1b[2J",
    "%YAML 1.1", "---", "...", "? a", "- - -", "[" * 50, "]", "'", '"', "#", "@", "`",
    "é", "\u2028", "\ufeff", "1e-3000", "-0", "+.5", "0.0e+0", "1e+3", "nan", "inf",
    "!!int", "!!float", "!!timestamp x", "!!bool x", "!!null x", "!!map []", "!!seq {}",
    "%YAML 1.2\n---\n", "%TAG ! tag:x,2000:\n---\n", "!x", "!<x>", "%YAML 9" + "9" * 5000,
    "!!omap [1]", "!!pairs [1]", "!!set [1]", "!!merge x", "!!value x", "!!int 0x", "!!float .",
]  # fmt: skip
TOKENS = [
    "\n", "\n  ", "\n    ", "\n- ", ": ", ":", " ", "- ", "[", "]", "{", "}", ", ", "&a ",
    "*a", "!!str ", "!!int ", "!!float ", "? ", "|", ">", "#", "'", '"', "---\n", "...\n",
]  # fmt: skip


def default_yaml() -> bytes:
    return (resources.files("rt_ctrl.configs") / "default.yaml").read_bytes()


def mutated(rng: random.Random, base: bytes) -> bytes:
    data = bytearray(base)
    for _ in range(rng.randint(1, 8)):
        i = rng.randrange(len(data) + 1)
        op = rng.randrange(5)
        if op == 0 and i < len(data):
            data[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            del data[i : i + rng.randint(1, 20)]
        elif op == 2:
            data[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
        elif op == 3:
            data[i:i] = rng.choice(TOKENS).encode()
        else:
            data[i:i] = rng.choice(ODD).encode("utf-8", "surrogatepass")
    return bytes(data)


def tokens(rng: random.Random) -> bytes:
    parts = []
    for _ in range(rng.randint(1, 30)):
        r = rng.random()
        if r < 0.35:
            parts.append(rng.choice([*KEYS, *SECTIONS]).split(".")[-1])
        elif r < 0.7:
            parts.append(rng.choice(TOKENS))
        else:
            parts.append(rng.choice(ODD))
    return "".join(parts).encode("utf-8", "surrogatepass")


def random_bytes(rng: random.Random) -> bytes:
    return bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))


def set_list(rng: random.Random) -> list[str]:
    out = []
    for _ in range(rng.randint(1, 4)):
        if rng.random() < 0.8:
            key = rng.choice([*KEYS, *SECTIONS, "a.b", "", ".", "controller..L"])
            out.append(f"{key}={rng.choice(ODD)}")
        else:
            out.append("".join(chr(rng.randrange(1, 0x250)) for _ in range(rng.randint(0, 30))))
    return out


def outcome(fn, *args) -> str:
    try:
        cfg = fn(*args)
    except ConfigError as exc:
        return "refused" if "\n" not in str(exc) else "escaped: multi-line ConfigError"
    except Exception as exc:  # the bug this script looks for
        return f"escaped: {type(exc).__name__}: {str(exc)[:120]}"
    return "accepted" if isinstance(cfg, Config) else "escaped: not a Config"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="inputs in all (default 100000)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    base = default_yaml()
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    escaped: list[tuple[str, object, str]] = []
    t0 = time.perf_counter()
    for i in range(args.n):
        kind = ("mutated", "tokens", "bytes", "set")[i % 4]
        if kind == "set":
            inp: object = set_list(rng)
            res = outcome(apply_overrides, Config(), inp)
        else:
            if kind == "mutated":
                inp = mutated(rng, base)
            elif kind == "tokens":
                inp = tokens(rng)
            else:
                inp = random_bytes(rng)
            res = outcome(config_from_bytes, inp, f"fuzz-{i}.yaml")
        key = res if not res.startswith("escaped") else "escaped"
        counts[kind][key] += 1
        if key == "escaped" and len(escaped) < 20:
            escaped.append((kind, inp, res))
    wall = time.perf_counter() - t0
    print(f"fuzz_inputs: {args.n} inputs, seed {args.seed}, {wall:.1f} s ({args.n / wall:.0f}/s)")
    print(f"{'kind':8s} {'inputs':>8s} {'accepted':>9s} {'refused':>9s} {'escaped':>8s}")
    total: collections.Counter = collections.Counter()
    for kind in ("mutated", "tokens", "bytes", "set"):
        c = counts[kind]
        total.update(c)
        print(
            f"{kind:8s} {sum(c.values()):8d} {c['accepted']:9d} {c['refused']:9d} {c['escaped']:8d}"
        )
    print(
        f"{'all':8s} {sum(total.values()):8d} {total['accepted']:9d} {total['refused']:9d} "
        f"{total['escaped']:8d}"
    )
    for kind, inp, res in escaped:
        print(f"ESCAPED ({kind}): {res}\n  input: {inp!r:.300}", file=sys.stderr)
    return 1 if total["escaped"] else 0


if __name__ == "__main__":
    sys.exit(main())
