"""Options on top of a scenario: the command line's (and a run.json's) overrides, checked and
applied (``apply_overrides``), and the parsing of their text forms (``--net SPEC``,
``--partition T1:T2:LABELS``)."""
from __future__ import annotations

from bridge.scenario.flags import DISTURBANCE_KEYWORDS
from bridge.scenario.controller_loader import load_entry, parse_param
from sim.faults import Fault, FaultError
from sim.network import CHANNEL_KEYS, ChannelSpec, Partition
from sim.scenario import Scenario, ScenarioError

# The keys ``apply_overrides`` takes: Scenario.with_overrides's, with net, link_net, partition,
# fault and controller(_param) in their command-line forms.
OPTION_KEYS = ("profile", "duration_s", "outer_rate_hz", "inner_rate_hz", "leader_kind", "exchange", "net",
               "link_net", "partition", "fault", "controller", "controller_param") + DISTURBANCE_KEYWORDS


def parse_channel_spec(text: str, what: str = "--net") -> dict:
    """'loss=0.3,burst=5,seed=1' -> {"loss": 0.3, "burst": 5.0, "seed": 1} (sim/network.py CHANNEL_KEYS)."""
    values = {}
    for item in filter(None, (x.strip() for x in str(text).split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in CHANNEL_KEYS:
            raise ScenarioError(f"bad {what} item {item!r}: want KEY=VALUE with KEY one of {', '.join(CHANNEL_KEYS)}")
        try:
            values[key] = int(value) if key == "seed" else float(value)
        except ValueError:
            raise ScenarioError(f"bad {what} item {item!r}: {value!r} is not a number") from None
    try:
        ChannelSpec().with_values(**values)
    except ValueError as exc:
        raise ScenarioError(f"bad {what} {text!r}: {exc}") from None
    return values


def parse_partition(text: str) -> Partition:
    """'T1:T2:LABELS', e.g. '6:8:3' or '6:8:2,3'."""
    parts = str(text).split(":")
    try:
        if len(parts) != 3:
            raise ValueError("want T1:T2:LABELS")
        return Partition(float(parts[0]), float(parts[1]), frozenset(int(x) for x in parts[2].split(",") if x.strip()))
    except ValueError as exc:
        raise ScenarioError(f"bad --partition {text!r}: {exc}") from None


def apply_overrides(s: Scenario, overrides: dict) -> Scenario:
    """The scenario with the options of a command line (or of a run.json) applied; the values are
    as the command line gives them (net: a SPEC string, partition and fault: lists of strings)."""
    unknown = sorted(set(overrides) - set(OPTION_KEYS))
    if unknown:
        raise ScenarioError(f"unknown option(s) {unknown}")
    o = dict(overrides)
    net = o.pop("net", None)
    link_net = o.pop("link_net", None)
    partitions = [parse_partition(p) for p in o.pop("partition", None) or []]
    try:
        faults = [Fault.parse(f) for f in o.pop("fault", None) or []]
    except FaultError as exc:
        raise ScenarioError(str(exc)) from None
    controller, params = o.pop("controller", None), o.pop("controller_param", None) or []
    if params and not controller:
        raise ScenarioError("--controller-param goes with --controller")
    entry = load_entry(controller, dict(parse_param(p) for p in params)) if controller else None
    return s.with_overrides(controller=entry, net=parse_channel_spec(net) if net else None,
                            link_net=parse_channel_spec(link_net, "--link-net") if link_net else None,
                            partitions=partitions, faults=faults, **o)
