"""``tellonav log info|recover`` and ``tellonav record`` (beside a live flight). ``tellonav sim record``,
a scripted simulated flight rendered straight into a log, is the simulator's (:mod:`tellonav.sim.record`)."""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
import threading
import time
import types
from pathlib import Path

from tellonav.cliargs import add_command
from tellonav.errors import LogError
from tellonav.jsonwire import fields
from tellonav.log.reader import open_log
from tellonav.log.recovery import Recovery, recover_log
from tellonav.log.summary import RECOVERY_NOTE_KEY, Bound, Damage, LogSummary


def register(subparsers: argparse._SubParsersAction) -> None:
    log = add_command(subparsers, "log", lambda args: _usage(log), "inspect and repair flight logs (MCAP)",
                      "Inspect (`info`) and repair (`recover`) MCAP flight logs.")  # fmt: skip
    log_sub = log.add_subparsers(dest="log_command", metavar="SUBCOMMAND")

    info = add_command(
        log_sub, "info", run_info,
        "channels, message counts, duration, and whether the log was closed cleanly or is damaged",
        "Print a flight log's channels, message counts and time span, and whether its writer closed it cleanly "
        "(a log left by a killed recorder is read up to its last complete chunk). Every chunk's CRC is checked "
        "(and the data-section CRC where there is one): a log that fails is reported damaged, with what its "
        "damaged chunks lost.",
    )  # fmt: skip
    info.add_argument("log", help="the .mcap file")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")

    rec = add_command(
        log_sub, "recover", run_recover, "rewrite a killed or damaged log into a valid, closed one",
        "Copy every message of the chunks of LOG that pass their checks (and its metadata and attachments) "
        "into a new, cleanly closed MCAP file, skipping damaged chunks (bad CRC, cut short, undecompressible, "
        "garbage) and saying how many messages and seconds of log time they lost.",
    )  # fmt: skip
    rec.add_argument("log", help="the damaged .mcap file")
    rec.add_argument("--out", required=True, help="where to write the recovered log (must differ from LOG)")
    rec.add_argument("--force", action="store_true", help="replace --out if it exists")

    record = add_command(
        subparsers, "record", run_record,
        "record a live Tello's commands, state and video into a flight log (no flying)",
        "Connect to a Tello (or the simulator), turn its video on and record everything the link carries until "
        "Ctrl-C or --duration. It sends only `command` and `streamon`: fly with something else.",
    )  # fmt: skip
    _add_record_arguments(record)


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


# --------------------------------------------------------------------------------------- log info


def _messages(n: int, n_min: int, bound: Bound) -> str:
    noun = "message" if n == 1 else "messages"
    if bound == Bound.EXACT:
        return f"{n} {noun} (exact)"
    if bound == Bound.ESTIMATE:
        return f"about {n} {noun} (at least {n_min})" if n_min else f"about {n} {noun}"
    return f"at least {n} {noun}"


def _seconds(s: float, bound: Bound) -> str:
    if bound == Bound.EXACT:
        return f"{s:.3f} s of log time (exact)"
    if bound == Bound.ESTIMATE:
        return f"about {s:.3f} s of log time"
    return f"at least {s:.3f} s of log time"


def describe_damage(d: Damage) -> str:
    """One line: where a damaged part of a log is, what is wrong with it and what it cost."""
    where = f"{d.what} at byte {d.offset} ({d.length} bytes): {d.reason}"
    if d.lost_messages == 0 and not d.chunks:
        if d.messages_bound == Bound.AT_LEAST:
            return f"{where}; an unknown number of messages lost (nothing left tells how many)"
        return f"{where}; no message lost ({d.evidence})"
    chunks = f"{d.chunks} chunk{'s' if d.chunks != 1 else ''}"
    when = ""
    if d.lost_start_ns is not None and d.lost_end_ns is not None:
        when = f" from {d.lost_start_ns / 1e9:.3f} s to {d.lost_end_ns / 1e9:.3f} s"
    elif d.lost_start_ns is not None:
        when = f" after {d.lost_start_ns / 1e9:.3f} s"
    elif d.lost_end_ns is not None:
        when = f" before {d.lost_end_ns / 1e9:.3f} s"
    lost = _messages(d.lost_messages, d.lost_messages_min, d.messages_bound)
    return f"{where}; {chunks} lost with {lost}{when} ({d.evidence})"


def describe_loss(s: LogSummary) -> str:
    """What the damage of a log adds up to, in one phrase."""
    parts = []
    if s.damaged_chunks:
        total = s.chunk_count + s.damaged_chunks
        parts.append(f"{s.damaged_chunks} of {total} chunks fail their checks")
    others = sorted({d.what for d in s.damage if not d.chunks})
    if others:
        parts.append("damaged " + ", ".join(others))
    if s.damaged_chunks or s.lost_messages_bound != Bound.EXACT:
        lost = _messages(s.lost_messages, s.lost_messages_min, s.lost_messages_bound)
        parts.append(f"lost {lost} and {_seconds(s.lost_s, s.lost_s_bound)}")
    else:
        parts.append("no message lost")
    return "; ".join(parts)


def format_summary(s: LogSummary) -> str:
    """The text ``tellonav log info`` prints."""
    lines = [f"file            {s.path} ({s.file_size_bytes / 1e6:.2f} MB, {s.library or 'unknown writer'})"]
    if s.closed_cleanly:
        lines.append("closed cleanly  yes")
    else:
        why = []
        if s.damaged:
            why.append(f"DAMAGED: {describe_loss(s)}")
        if not s.writer_finished:
            why.append("the writer did not finish")
        lines.append(
            f"closed cleanly  NO: {'; '.join(why)}; {s.recovered_messages} messages read from "
            f"{s.chunk_count} complete chunks (`tellonav log recover` rewrites them into a clean file)"
        )
    for d in s.damage:
        lines.append(f"damage          {describe_damage(d)}")
    if s.orphaned_messages:
        lines.append(
            f"orphaned        {s.orphaned_messages} messages of good chunks are on channels defined only in "
            "damaged ones: read without their topic or schema"
        )
    if s.start_ns is None:
        lines.append("messages        0")
    else:
        lines.append(
            f"messages        {s.message_count} from {s.start_ns / 1e9:.3f} s to {s.end_ns / 1e9:.3f} s "  # type: ignore[operator]
            f"(duration {s.duration_s:.3f} s)"
        )
    lines.append("channels")
    width = max([len(c.topic) for c in s.channels] + [5])
    for c in s.channels:
        rate = f"{c.message_count / s.duration_s:7.1f} Hz" if s.duration_s > 0 else "       -  "
        lines.append(f"  {c.topic:<{width}}  {c.message_count:>8}  {rate}  {c.message_encoding}/{c.schema_name or '-'}")
    if s.metadata_names:
        lines.append("metadata        " + ", ".join(s.metadata_names))
    if s.attachment_names:
        lines.append("attachments     " + ", ".join(s.attachment_names))
    return "\n".join(lines)


def damage_json(d: Damage) -> dict[str, object]:
    return fields(d, "what offset length reason chunks lost_messages lost_messages_min messages_bound lost_start_ns "
                  "lost_end_ns lost_seconds=lost_s span_bound evidence")  # fmt: skip


def summary_json(s: LogSummary) -> dict[str, object]:
    return {
        **fields(s, "path library closed_cleanly writer_finished damaged damaged_chunks lost_messages "
                 "lost_messages_min lost_messages_bound lost_seconds=lost_s lost_seconds_bound=lost_s_bound "
                 "orphaned_messages incomplete_tail_bytes"),
        "damage": [damage_json(d) for d in s.damage],
        **fields(s, "recovered_messages message_count start_ns end_ns duration_s chunk_count file_size_bytes"),
        "channels": [fields(c, "topic message_count message_encoding schema_name schema_encoding") for c in s.channels],
        "metadata": list(s.metadata_names),
        "attachments": list(s.attachment_names),
    }  # fmt: skip


def run_info(args: argparse.Namespace) -> int:
    with open_log(args.log) as reader:
        s = reader.summary()
        meta = reader.metadata()
    if args.json:
        out = summary_json(s)
        out["metadata"] = meta
        print(json.dumps(out, indent=2))
    else:
        print(format_summary(s))
        for name, data in meta.items():
            for key, value in data.items():
                print(f"  {name}.{key}: {value}")
    return 0


def format_recovery(r: Recovery, out: str) -> str:
    """The text ``tellonav log recover`` prints."""
    w, src = r.written, r.source
    lines = [f"tellonav log recover: wrote {w.message_count} messages ({w.duration_s:.3f} s) to {out}"]
    if src.damaged:
        lines.append(f"  the source is damaged: {describe_loss(src)}")
        lines.extend(f"  {describe_damage(d)}" for d in src.damage)
    if not src.writer_finished:
        lines.append("  the source's writer did not finish: what it had not yet flushed is not in the file")
    if src.orphaned_messages:
        lines.append(
            f"  kept {src.orphaned_messages} messages whose channel or schema was defined only in a damaged "
            f"chunk (their channels carry a {RECOVERY_NOTE_KEY!r} metadata note)"
        )
    return "\n".join(lines)


def run_recover(args: argparse.Namespace) -> int:
    if Path(args.out).exists() and not args.force:
        # nothing recorded is lost: an existing file (perhaps another flight's log) is never overwritten
        raise LogError(f"{args.out}: exists; give another --out, or --force to replace it")
    print(format_recovery(recover_log(args.log, args.out), args.out))
    return 0


# --------------------------------------------------------------------------------------- record


def _add_record_arguments(p: argparse.ArgumentParser) -> None:
    from tellonav.cliargs import add_duration_argument
    from tellonav.tello.cli import add_link_arguments

    add_link_arguments(p)
    p.add_argument("--out", metavar="OUT.mcap", help="log file (default logs/<UTC time>-record.mcap)")
    add_duration_argument(p, "until Ctrl-C")
    p.add_argument("--no-video", action="store_true", help="do not send streamon")


class _StopFlag:
    """Set by SIGINT/SIGTERM so the recorder closes the log properly instead of dying mid-chunk."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._old: dict[int, object] = {}

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: types.FrameType | None) -> None:
        self.event.set()

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)  # type: ignore[arg-type]


def run_record(args: argparse.Namespace) -> int:
    from tellonav.cliargs import default_log_path
    from tellonav.log.writer import FlightLogWriter
    from tellonav.tello.cli import link_config_from_args
    from tellonav.tello.link import Tello

    cfg = link_config_from_args(args)
    out = Path(args.out) if args.out else default_log_path("record")
    started = time.monotonic()
    with _StopFlag() as stop, FlightLogWriter.open(out) as writer:
        writer.write_run_info(command_line=shlex.join(sys.argv), drone=f"{cfg.drone_ip}:{cfg.drone_cmd_port}")
        with Tello(cfg, observer=writer) as tello:
            state = tello.connect()
            if not args.no_video:
                tello.streamon()
            print(
                f"tellonav record: recording {cfg.drone_ip} (SDK {state.sdk} state, battery "
                f"{state.battery_frac * 100:.0f} %) to {out}; Ctrl-C stops",
                flush=True,
            )
            deadline = started + args.duration if args.duration else None
            while not stop.event.is_set():
                remaining = 1.0 if deadline is None else min(1.0, deadline - time.monotonic())
                if remaining <= 0:
                    break
                stop.event.wait(remaining)
                tello.check()
                writer.flush()  # a quiet link must not keep its last second in memory
        # The Tello (and its threads calling the writer) is closed before the log is.
    with open_log(out) as reader:
        s = reader.summary()
    print(f"tellonav record: {s.message_count} messages, {s.duration_s:.1f} s, closed {out}", flush=True)
    return 0
