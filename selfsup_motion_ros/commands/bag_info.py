"""``selfsup-motion bag-info BAG``: topics, types, message counts, rates and the time span of a bag."""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime, timezone

from selfsup_motion_ros.core.types import NS_PER_S
from selfsup_motion_ros.data.bag import BagReader, TopicSummary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory (rosbag2, MCAP or sqlite3), or a single .mcap / .db3 file")


def _utc(stamp_ns: int) -> str:
    return datetime.fromtimestamp(stamp_ns / NS_PER_S, tz=timezone.utc).isoformat(timespec="milliseconds")


def _one_line(value: str) -> str:
    """A custom_data value on one line: compact JSON if it is JSON (e.g. a conversion report), else as is."""
    try:
        return json.dumps(json.loads(value), separators=(",", ":"), sort_keys=True)
    except ValueError:
        return value.replace("\n", " ")


def format_summary(path: str, topics: dict[str, TopicSummary], *, start_ns: int, end_ns: int, message_count: int,
                   custom_data: dict[str, str]) -> str:
    """The text bag-info prints: header lines, then one row per topic."""
    lines = [f"bag:      {path}"]
    if message_count:
        last_ns = max(end_ns - 1, start_ns)  # rosbags' end time is one past the last message
        lines += [f"span:     {_utc(start_ns)} .. {_utc(last_ns)} ({(last_ns - start_ns) / NS_PER_S:.3f} s)",
                  f"start:    {start_ns} ns"]
    lines += [f"messages: {message_count}", ""]
    width_topic = max([len("topic")] + [len(t) for t in topics])
    width_type = max([len("type")] + [len(s.msgtype) for s in topics.values()])
    lines.append(f"{'topic':<{width_topic}}  {'type':<{width_type}}  {'count':>7}  {'rate Hz':>8}")
    for s in topics.values():
        lines.append(f"{s.topic:<{width_topic}}  {s.msgtype:<{width_type}}  {s.count:>7}  {s.rate_hz:>8.2f}")
    for key, value in sorted(custom_data.items()):
        lines.append(f"custom_data {key}: {_one_line(value)}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        with BagReader(args.bag) as reader:
            text = format_summary(args.bag, reader.summary(), start_ns=reader.start_ns, end_ns=reader.end_ns,
                                  message_count=reader.message_count, custom_data=reader.custom_data)
    except (FileNotFoundError, ValueError) as err:
        print(f"bag-info: {err}", file=sys.stderr)
        return 1
    print(text)
    return 0
