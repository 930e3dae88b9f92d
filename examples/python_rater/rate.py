#!/usr/bin/env python3
"""A rater for a live mlrl training, in Python over iceoryx2.

Attaches to the training running in --run-dir, takes the simulated raters'
queries (the segments with their true per-step rewards), rates each segment
from its true return and sends the ratings to the learner until it
acknowledges them. It stops on SIGINT or SIGTERM, after --max ratings are
acknowledged, or when the run's status leaves "running"; stopping, it waits
up to a second for the acks of what it sent, then detaches.

The rule: dm_control's rewards lie in [0, 1], so a segment of T steps has a
return in [0, T]; with n classes, class = min(n - 1, floor(n * return / T))
(equal-width bins; 0 is the lowest).

What it relies on, and where both sides read it:
  - the service names and iceoryx2 file prefix: transport/src/names.rs
    (`ServiceNames`), mirrored in `ServiceNames` below;
  - the messages, their byte layout and the exactly-once rule: the module doc
    of shared/src/rating_wire.rs, mirrored by the ctypes structures below.

Sequence numbers: at every attach it picks a fresh random 64-bit source id,
so its seqs start at 1 and the learner (which applies, per source, exactly
last + 1) has no history for it. An ack (cumulative `upto`) settles every
rating up to it; a rating not yet acknowledged is sent again every
RESEND_AFTER seconds. A new attempt of the run (status.json's attempt or
started_unix changes) is a new learner: the rater detaches, forgets what the
old learner never acknowledged, and attaches again.

    .deps/venv/bin/python examples/python_rater/rate.py --run-dir runs/x [--max N] [--log FILE]
    .deps/venv/bin/python examples/python_rater/rate.py --layout [--run-dir DIR]   # JSON
"""

import argparse
import ctypes
import gc
import json
import math
import os
import random
import signal
import sys
import time

# --- The wire (shared/src/rating_wire.rs) ---------------------------------------

RATING_WIRE_VERSION = 1
ID_BYTES = 40
TASK_BYTES = 24
REASON_BYTES = 112

u32, u64, u8 = ctypes.c_uint32, ctypes.c_uint64, ctypes.c_uint8


class QueryHeader(ctypes.Structure):
    """The user header of a query; its payload is `[f64]`: states (T x S),
    actions (T x A), rewards (T)."""

    _fields_ = [
        ("version", u32),
        ("classes", u32),
        ("steps", u32),
        ("state_dim", u32),
        ("action_dim", u32),
        ("has_rewards", u32),
        ("round", u64),
        ("id", u8 * ID_BYTES),
        ("task", u8 * TASK_BYTES),
    ]

    @staticmethod
    def type_name():
        return "mlrl::rating_wire::QueryHeader/1"


class RatingMsg(ctypes.Structure):
    _fields_ = [
        ("version", u32),
        ("class_", u32),
        ("source", u64),
        ("seq", u64),
        ("id", u8 * ID_BYTES),
    ]

    @staticmethod
    def type_name():
        return "mlrl::rating_wire::RatingMsg/1"


class AckMsg(ctypes.Structure):
    _fields_ = [
        ("version", u32),
        ("_pad", u32),
        ("source", u64),
        ("upto", u64),
        ("refused_seq", u64),
        ("reason", u8 * REASON_BYTES),
    ]

    @staticmethod
    def type_name():
        return "mlrl::rating_wire::AckMsg/1"


# The layouts of shared/src/rating_wire.rs (its test asserts the same numbers).
LAYOUT = {
    "QueryHeader": {"size": 96, "align": 8, "offsets": {
        "version": 0, "classes": 4, "steps": 8, "state_dim": 12, "action_dim": 16,
        "has_rewards": 20, "round": 24, "id": 32, "task": 72}},
    "RatingMsg": {"size": 64, "align": 8, "offsets": {
        "version": 0, "class": 4, "source": 8, "seq": 16, "id": 24}},
    "AckMsg": {"size": 144, "align": 8, "offsets": {
        "version": 0, "_pad": 4, "source": 8, "upto": 16, "refused_seq": 24, "reason": 32}},
}


def layout_of(t):
    """Size, alignment and field offsets of a ctypes structure (`class_` as `class`)."""
    return {
        "size": ctypes.sizeof(t),
        "align": ctypes.alignment(t),
        "offsets": {name.rstrip("_") if name == "class_" else name: getattr(t, name).offset
                    for name, _ in t._fields_},
    }


for _t in (QueryHeader, RatingMsg, AckMsg):
    assert layout_of(_t) == LAYOUT[_t.__name__], (_t.__name__, layout_of(_t))


def to_fixed(text, n):
    b = text.encode()
    if len(b) > n or b"\0" in b:
        raise ValueError(f"{text!r} does not fit {n} bytes of NUL-free UTF-8")
    return b + b"\0" * (n - len(b))


def from_fixed(arr):
    return bytes(arr).split(b"\0", 1)[0].decode(errors="replace")


def rating_msg(source, seq, segment_id, cls):
    m = RatingMsg(version=RATING_WIRE_VERSION, class_=cls, source=source, seq=seq)
    ctypes.memmove(m.id, to_fixed(segment_id, ID_BYTES), ID_BYTES)
    return m


# --- The run's names (transport/src/names.rs) -----------------------------------

def fnv1a(data):
    """64-bit FNV-1a."""
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


class ServiceNames:
    """The run's services: named by the FNV-1a hash of the run directory's
    canonical path (symlinks resolved, as Rust's `canonicalize`)."""

    def __init__(self, run_dir):
        self.run_dir = os.path.realpath(run_dir, strict=True)
        self.hash = fnv1a(os.fsencode(self.run_dir))

    def shm_prefix(self):
        return f"mlrl_{self.hash:016x}_"

    def service(self, what):
        return f"mlrl/{self.hash:016x}/{what}"


assert fnv1a(b"") == 0xCBF29CE484222325 and fnv1a(b"foobar") == 0x85944171F73967E8


# --- The rule -------------------------------------------------------------------

def rate(rewards, classes):
    """Equal-width bins of the return over [0, T] (dm_control rewards lie in [0, 1])."""
    t = len(rewards)
    ret = math.fsum(rewards)
    if not math.isfinite(ret):
        raise RuntimeError(f"a segment's return is {ret}")
    return min(classes - 1, max(0, math.floor(classes * ret / t))), ret


# --- Attaching ------------------------------------------------------------------

RESEND_AFTER = 0.5
POLL_EVERY = 0.02
CHECK_EVERY = 0.5


def say(msg):
    print(f"rate.py: {msg}", file=sys.stderr, flush=True)


def read_status(run_dir):
    try:
        with open(os.path.join(run_dir, "status.json")) as f:
            return json.load(f)
    except (FileNotFoundError, json.JSONDecodeError):
        return None


class Ends:
    """The rater's ends of the run's rating services (queries with rewards
    in, ratings out, acks in), on a node of the run's prefix."""

    def __init__(self, iox, names):
        self.iox = iox
        self.prefix = names.shm_prefix()
        self.config = iox.config.default()
        self.config.global_cfg.prefix = iox.FileName.new(names.shm_prefix())
        self.node = (
            iox.NodeBuilder.new()
            .name(iox.NodeName.new("mlrl-rater-python"))
            .config(self.config)
            .signal_handling_mode(iox.SignalHandlingMode.Disabled)
            .create(iox.ServiceType.Ipc)
        )
        try:
            def service(what):
                return self.node.service_builder(iox.ServiceName.new(names.service(what)))

            q = service("queries_sim").publish_subscribe(iox.Slice[ctypes.c_double]) \
                .user_header(QueryHeader).open()
            r = service("ratings").publish_subscribe(RatingMsg).open()
            a = service("acks").publish_subscribe(AckMsg).open()
            self.services = (q, r, a)
            self.queries = q.subscriber_builder().buffer_size(1024).create()
            self.ratings = r.publisher_builder().create()
            self.acks = a.subscriber_builder().buffer_size(256).create()
        except Exception:
            self.close()
            raise

    def receive_queries(self):
        """(header, rewards, first and last state's time) of each query that
        arrived, copied out of shared memory."""
        out = []
        while True:
            sample = self.queries.receive()
            if sample is None:
                return out
            h = QueryHeader()
            ctypes.memmove(ctypes.byref(h), sample.user_header_ptr, ctypes.sizeof(h))
            # The element count is the sample header's; the Python binding's
            # `payload().len()` of a slice counts bytes (0.10.0).
            n = sample.header.number_of_elements
            ptr = sample.payload_ptr
            t, s, a = h.steps, h.state_dim, h.action_dim
            if h.version != RATING_WIRE_VERSION or n != t * (s + a + 1) or t == 0 or s == 0:
                raise RuntimeError(
                    f"query {from_fixed(h.id)}: wire version {h.version}, {n} values, "
                    f"expected version {RATING_WIRE_VERSION} and {t} x ({s} + {a} + 1)")
            values = (ctypes.c_double * n).from_address(ptr)
            rewards = list(values[t * (s + a):])
            times = (values[0], values[(t - 1) * s])
            sample.delete()
            out.append((h, rewards, times))

    def send(self, msg):
        self.ratings.update_connections()
        self.ratings.send_copy(msg)

    def receive_acks(self):
        out = []
        while True:
            sample = self.acks.receive()
            if sample is None:
                return out
            a = AckMsg()
            ctypes.memmove(ctypes.byref(a), sample.payload_ptr, ctypes.sizeof(a))
            sample.delete()
            out.append(a)

    def close(self):
        """Drops the ports and the node; removes the prefix's node counter
        when no node of the run is left (as the Rust ends do)."""
        for name in ("queries", "ratings", "acks"):
            port = getattr(self, name, None)
            if port is not None:
                port.delete()
                setattr(self, name, None)
        self.services = ()
        node, self.node = getattr(self, "node", None), None
        if node is None:
            return
        del node
        gc.collect()
        nodes = self.iox.Node.list(self.iox.ServiceType.Ipc, self.config)
        if not nodes:
            for f in os.listdir("/dev/shm"):
                if f.startswith(self.prefix) and f.endswith(".global_mgmt"):
                    try:
                        os.unlink(os.path.join("/dev/shm", f))
                    except FileNotFoundError:
                        pass


NOT_LIVE = ("DoesNotExist", "IsMarkedForDestruction", "HangsInCreation")


def attach(iox, names):
    """The ends, or None while the run's services are not there (yet, or any
    more)."""
    try:
        return Ends(iox, names)
    except iox.PublishSubscribeOpenError as e:
        if any(m in str(e) for m in NOT_LIVE):
            return None
        raise


class Rater:
    """One attach's ratings: seqs from 1 under a fresh source id."""

    def __init__(self, ends, log):
        self.ends = ends
        self.log = log
        self.source = random.SystemRandom().getrandbits(64) or 1
        self.next_seq = 1
        self.seen = set()
        self.unacked = {}  # seq -> [msg, last sent, record]
        self.acked = 0
        self.applied = 0
        self.refused = 0

    def rate_new(self, room):
        """Rates the queries that arrived (at most `room` new ones)."""
        for h, rewards, times in self.ends.receive_queries():
            seg = from_fixed(h.id)
            if seg in self.seen or room <= 0:
                continue
            if h.has_rewards != 1:
                raise RuntimeError(f"query {seg} carries no rewards")
            self.seen.add(seg)
            cls, ret = rate(rewards, h.classes)
            seq = self.next_seq
            self.next_seq += 1
            record = {
                "source": self.source, "seq": seq, "id": seg, "class": cls, "return": ret,
                "round": h.round, "classes": h.classes, "task": from_fixed(h.task),
                "steps": h.steps, "state_dim": h.state_dim, "action_dim": h.action_dim,
                "time_first": times[0], "time_last": times[1],
            }
            self.unacked[seq] = [rating_msg(self.source, seq, seg, cls), None, record]
            room -= 1

    def deliver(self):
        now = time.monotonic()
        for seq in sorted(self.unacked):
            entry = self.unacked[seq]
            if entry[1] is None or now - entry[1] >= RESEND_AFTER:
                self.ends.send(entry[0])
                if entry[1] is None and self.log:
                    self.log.write(json.dumps(entry[2]) + "\n")
                    self.log.flush()
                entry[1] = now
        for ack in self.ends.receive_acks():
            if ack.source != self.source:
                continue
            if ack.refused_seq and ack.refused_seq in self.unacked:
                self.refused += 1
                rec = self.unacked[ack.refused_seq][2]
                say(f"the learner refused rating {ack.refused_seq} (segment {rec['id']}): "
                    f"{from_fixed(ack.reason)}")
                rec["refused"] = from_fixed(ack.reason)
            if ack.upto >= self.next_seq:
                # The learner has applied seqs of this source we never sent
                # (a source id in use before): go on after them.
                say(f"the learner's last seq of source {self.source:x} is {ack.upto}: "
                    "renumbering")
                self.renumber(ack.upto + 1)
                continue
            for seq in [s for s in self.unacked if s <= ack.upto]:
                if "refused" not in self.unacked.pop(seq)[2]:
                    self.applied += 1
            self.acked = max(self.acked, ack.upto)

    def renumber(self, first):
        old = [self.unacked[s] for s in sorted(self.unacked)]
        self.unacked = {}
        self.next_seq = first
        for msg, _, rec in old:
            seq = self.next_seq
            self.next_seq += 1
            msg.seq = seq
            rec["seq"] = seq
            self.unacked[seq] = [msg, None, rec]


def run(args):
    import iceoryx2 as iox

    iox.set_log_level_from_env_or(iox.LogLevel.Warn)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    if not os.path.isdir(args.run_dir):
        say(f"--run-dir {args.run_dir}: no such directory")
        return 2
    names = ServiceNames(args.run_dir)
    log = open(args.log, "a") if args.log else None
    applied = 0
    rater, attempt, next_check = None, None, 0.0
    started = time.monotonic()
    ended = None
    try:
        while not stop:
            now = time.monotonic()
            if now >= next_check:
                next_check = now + CHECK_EVERY
                status = read_status(names.run_dir)
                state = status and status.get("state")
                this = status and (status.get("attempt"), status.get("started_unix"))
                if rater is not None and this != attempt:
                    say("a new attempt of the run: attaching again")
                    applied += rater.applied
                    rater.ends.close()
                    rater = None
                if state not in (None, "running"):
                    ended = state
                    break
                if rater is None:
                    ends = attach(iox, names)
                    if ends is not None:
                        rater, attempt = Rater(ends, log), this
                        say(f"attached to {names.run_dir} as source {rater.source:x}")
                    elif now - started > args.wait_secs:
                        say(f"no live training of {names.run_dir} within {args.wait_secs} s")
                        return 1
            if rater is not None:
                room = None if args.max is None else args.max - applied - rater.applied \
                    - len(rater.unacked)
                rater.rate_new(math.inf if room is None else room)
                rater.deliver()
                if args.max is not None and applied + rater.applied >= args.max:
                    break
            time.sleep(POLL_EVERY)
        if rater is not None and (ended is not None or stop):
            # Detaching: a last look at the acks of what was sent.
            deadline = time.monotonic() + 1.0
            while rater.unacked and time.monotonic() < deadline:
                rater.deliver()
                time.sleep(POLL_EVERY)
    finally:
        if rater is not None:
            applied += rater.applied
            rater.ends.close()
        if log:
            log.close()
    why = "stopped by a signal" if stop else (f"the run is {ended}" if ended else "done")
    say(f"{applied} ratings applied; {why}")
    return 0


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run-dir", help="the run directory of a running rbrl or rbrl-kl training")
    p.add_argument("--max", type=int, help="stop after this many ratings are applied")
    p.add_argument("--log", help="append one JSON line per rating as it is first sent")
    p.add_argument("--wait-secs", type=float, default=60.0,
                   help="how long to wait for the training to go live (default 60)")
    p.add_argument("--layout", action="store_true",
                   help="print the wire structures' sizes and offsets (and with --run-dir "
                        "the run's service names) as JSON and exit")
    args = p.parse_args()
    if args.layout:
        out = {t.__name__: layout_of(t) for t in (QueryHeader, RatingMsg, AckMsg)}
        if args.run_dir:
            names = ServiceNames(args.run_dir)
            out["names"] = {"prefix": names.shm_prefix(),
                            **{w: names.service(w) for w in ("queries_sim", "ratings", "acks")}}
        print(json.dumps(out))
        return 0
    if not args.run_dir:
        p.error("--run-dir is required")
    if args.max is not None and args.max < 1:
        p.error("--max must be at least 1")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
