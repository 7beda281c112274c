"""Compare the run bags of two results folders message by message: ``compare_bags.py A B [--root-a P --root-b Q]``.

For every bag of A with a bag of the same name in B: every topic's (log time, payload) list must be equal.
``/events`` and ``/robot_description`` are compared as text, with A's source root replaced by B's (the
recorded paths of gain, task and URDF files name the checkout) and the configuration's file texts left
out (a comment changed in a YAML file is not a change of the run); events of one stamp are compared as a
set, since in the node graph their arrival order at t = 0 is DDS's. Prints one line per bag and exits 1
if any differ. Used to show that a refactoring left the bags as they were (a worktree of the old commit
as A).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from panda_bench_sim.contract.bag_format import read_bag_metadata  # noqa: E402
from panda_bench_sim.contract.cdr import string_from_cdr  # noqa: E402

TEXT_TOPICS = ("/events", "/robot_description")


def without_file_texts(value):
    if isinstance(value, dict):
        return {k: without_file_texts(v) for k, v in value.items() if k != "text"}
    if isinstance(value, list):
        return [without_file_texts(v) for v in value]
    return value


def normalised(text: str, replace: list[tuple[str, str]]) -> str:
    for old, new in replace:
        text = text.replace(old, new)
    try:
        return json.dumps(without_file_texts(json.loads(text)), sort_keys=True)
    except ValueError:
        return text


def messages(bag: Path, replace) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            payload = normalised(string_from_cdr(raw), replace) if conn.topic in TEXT_TOPICS else bytes(raw)
            out.setdefault(conn.topic, []).append((t, payload))
    for topic in TEXT_TOPICS:
        if topic in out:
            out[topic] = sorted(out[topic])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--root-a", default=None, help="source root A's bags name (default: none replaced)")
    p.add_argument("--root-b", default=None, help="source root B's bags name")
    args = p.parse_args(argv)
    replace = [(str(args.a.resolve()), str(args.b.resolve()))]
    if args.root_a and args.root_b:
        replace.insert(0, (args.root_a, args.root_b))
    bags = sorted(d for d in args.a.iterdir() if (d / "metadata.yaml").is_file())
    if not bags:
        print(f"{args.a}: no bags", file=sys.stderr)
        return 1
    differ = 0
    for bag_a in bags:
        bag_b = args.b / bag_a.name
        if not (bag_b / "metadata.yaml").is_file():
            print(f"{bag_a.name}: missing in {args.b}")
            differ += 1
            continue
        a, b = messages(bag_a, replace), messages(bag_b, replace)
        (config_a, status_a), (config_b, status_b) = read_bag_metadata(bag_a), read_bag_metadata(bag_b)
        config_a = json.loads(normalised(json.dumps(config_a), replace))
        config_b = without_file_texts(config_b)
        topics = [t for t in sorted(set(a) | set(b)) if a.get(t) != b.get(t)]
        same = not topics and config_a == config_b and status_a == status_b
        differ += not same
        n = sum(len(v) for v in a.values())
        print(f"{bag_a.name}: {n} messages, " + ("identical" if same else
              f"DIFFER (topics {topics}, config {'same' if config_a == config_b else 'differs'}, "
              f"status {'same' if status_a == status_b else 'differs'})"))
    print(f"{len(bags) - differ} of {len(bags)} bags identical")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
