"""Every human-readable text of a run, and its JSON form.

``format_table`` (the certificate), ``format_summary`` (the audit table
under every mode), ``format_emulation`` (an emulation's own lines: the run,
the injected model, delivery, dropped packets), ``wrote`` (the files line);
``json_safe``/``json_text`` turn a summary into strict JSON (non-finite
numbers become null). Nothing here computes a figure: each reads a summary
(metrics.summarize, monitor.Monitor.summary) or a Certificate.
"""

from __future__ import annotations

import json
import math

from .certificate import DBAR_MARGIN, Certificate


def json_safe(x):
    """``x`` with every non-finite float replaced by None and dict keys as
    strings, for strict JSON."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def json_text(obj) -> str:
    """``obj`` as indented strict JSON, one trailing newline."""
    return json.dumps(json_safe(obj), indent=2) + "\n"


def format_table(cert: Certificate) -> str:
    est = lambda flag: " (estimated)" if flag else ""  # noqa: E731
    lines = [
        f"certificate for scenario '{cert.scenario}' (thm:main)",
        f"  z_low = {cert.z_low:.6g}, z_high = {cert.z_high:.6g}, D = {cert.D:.6g}"
        f"{est(cert.bounds_estimated)}",
        f"  leader: vbar_0 = {cert.vbar0:.6g}{est(cert.rate_estimated)}, tau_0 = {cert.tau0:.6g} s",
        f"  sigma_min(W) = {cert.sigma_min:.7f}",
        "",
        f"  {'i':>3} {'h_i':>6} {'Delta_i':>9} {'e_i(0)':>9} {'ebar_i':>8} {'d0_i':>8} "
        f"{'dbar_i':>11} {'beta_i':>12} {'vbar_i':>10} {'tau_i':>10} {'sbar_i':>10}",
    ]
    for f in cert.followers:
        lines.append(
            f"  {f.id:>3} {f.h:>6.3g} {f.delta:>9.4g} {f.e0:>9.4g} {f.ebar:>8.4g} {f.d0:>8.4g} "
            f"{f.dbar:>11.4e} {f.beta:>12.9f} {f.vbar:>10.4e} "
            f"{f.tau:>10.4e} {f.sbar:>10.4e}")
    # dbar_i and the supremum dbar_sup differ by DBAR_MARGIN by construction: one column,
    # and a line saying so (printed side by side they were identical to 5 digits)
    lines += [f"  dbar_i is {DBAR_MARGIN:g} (relative) below the supremum of eq:d_condition "
              "(a strict inequality; the supremum is 'dbar_sup' in --json)",
              "",
              f"  eq:leader_result: ||z - 1 z_0|| <= {cert.leader_bound_0:.6g} at t = 0, "
              f"-> {cert.leader_bound_inf:.6g} as t -> inf"]
    if cert.network is not None:
        lines += ["", format_network(cert)]
    return "\n".join(lines)


def format_network(cert: Certificate) -> str:
    """The network-aware constants (cert.network, docs/network.md) beside the ideal ones."""
    net = cert.network
    b = net.budget
    by_id = {f.id: f for f in cert.followers}
    lines = [
        f"network-aware certificate (docs/network.md): delay <= D = {b.delay:g} s, jitter "
        f"J = {b.jitter:g} s, at most L = {b.losses} consecutive losses per edge"
        + ("".join(f"; {q}-{i}: D = {e.delay:g} s, J = {e.jitter:g} s, L = {e.losses}"
                   for (q, i), e in b.edges)),
        f"  {'i':>3} {'Delta_i':>9} {'Delta_i^net':>11} {'sbar_i':>10} {'sbar_i^net':>10} "
        f"{'P_i^inf,net':>11} {'ebar_i':>8} {'D_i max [s]':>11} {'reset':>6}",
    ]
    for n in net.followers:
        f = by_id[n.id]
        lines.append(f"  {n.id:>3} {f.delta:>9.4g} {n.delta_net:>11.4e} {f.sbar:>10.4e} "
                     f"{n.sbar_net:>10.4e} {n.envelope_inf:>11.4e} {n.ebar:>8.4g} "
                     f"{_margin(n.delay_max, b.jitter):>11} "
                     f"{'paper' if n.paper_reset_suffices else 'seq':>6}")
    reset = ("here it resets as the paper's eq:s_reset does (L = 0 and J < tau_q of every "
             "transmitter: one sample per sender per update)" if net.paper_reset_suffices else
             "reset 'paper': at this follower it resets as eq:s_reset does (L = 0, J < tau_q of "
             "its in-neighbours); 'seq': one update may advance a sender by several samples, "
             "and the bounds need the sequence-aware reset")
    lines += [
        "  (Delta_i^net = Delta_i + sum_q a_iq (L c_q + vbar_q D): eq:actual_local; sbar_i^net = "
        "Delta_i sum_q (L + N_q), N_q = sum_r min(1, exp(-theta_i (r tau_q - J))): eq:s_result; "
        "P_i^inf,net = rho_i^inf + Delta_i^net + sbar_i^net)",
        "  eq:sampled_local, eq:d_condition, beta_i, vbar_i and tau_q do not depend on the network "
        "(with the sequence-aware reset s_i += m Delta_i); " + reset,
        f"  eq:leader_result (network-aware): ||z - 1 z_0|| <= {net.leader_bound_0:.6g} at t = 0, "
        f"-> {net.leader_bound_inf:.6g} as t -> inf",
        "  delay margin (for this J and L, the largest D with P_i^inf,net < ebar_i for every "
        "follower; ebar_i = h_i D bounds every |e_i| anyway, eq:interval_invariance): "
        f"{_margin(net.delay_margin, b.jitter)}"
        + ("" if net.delay_margin is None else
           f"; D = {b.delay:g} s is " + ("within it" if b.delay < net.delay_margin else
                                         "NOT within it")),
    ]
    return "\n".join(lines)


def _margin(d, jitter: float) -> str:
    if d is None or not d >= jitter:
        return "none" if d is None or d < jitter else "-"
    return "unbounded" if math.isinf(d) else f"{d:.6g} s"



def format_summary(summary: dict, cert: Certificate | None = None) -> str:
    tx = summary["transmissions"]
    gap = summary["min_inter_event"]
    v = summary["violations"]
    barrier = summary.get("barrier_faults", {}).get("total", 0)   # emulations only
    held = all(n == 0 for n in v.values()) and not barrier
    lines = [
        f"scenario '{summary['scenario']}'  mode {summary['mode']}  horizon {summary['horizon']:g} s"
        f"  wall {summary['wall_time']:.3f} s",
        f"  transmissions after t=0: {tx['total']}   min inter-event time: "
        f"{_fmt(gap['overall'])} s",
        "",
        f"  {'node':>4} {'tx':>6} {'min gap [s]':>12} {'tau_q [s]':>10} {'max s_i':>10} "
        f"{'sbar_i':>10} {'s/sbar':>9} {'adverse':>8}",
    ]
    taus = {}
    if cert:
        taus = {"0": cert.tau0, **{str(f.id): f.tau for f in cert.followers}}
    for node, count in tx["per_node"].items():
        s = summary["max_s"].get(node)
        sbar = cert.sbar.get(int(node)) if cert and node != "0" else None
        adv = summary["adverse_receptions"].get(node)
        tau = taus.get(node)
        lines.append(f"  {node:>4} {count:>6} {_fmt(gap['per_node'][node]):>12} "
                     f"{_fmt(None if tau is None or math.isinf(tau) else tau):>10} "
                     f"{_fmt(s):>10} {_fmt(sbar):>10} "
                     f"{'-' if s is None or not sbar else f'{s / sbar:.4g}':>9} "
                     f"{'' if adv is None else adv:>8}")
    lines.append("  (tx: broadcasts after t=0; tau_q: certified bound on the min gap; s/sbar: max s_i "
                 "over its bound eq:sbar; adverse: receptions that raised s_i, eq:s_reset)")
    mn = summary["max_normalized"]
    le = summary["leader_error"]
    if cert:
        short = [q for q, g in gap["per_node"].items()
                 if g is not None and taus.get(q) is not None and g < taus[q]]
        lines.append("  certified dwell times tau_q (eq:follower_dwell, eq:leader_dwell): "
                     + ("every gap >= tau_q" if not short else f"gaps below tau_q at nodes {short}"))
    lines += [
        "",
        f"  max |ehat_i|/(rho_i+s_i) = {mn['sampled']:.6f}   "
        f"max |e_i|/(rho_i+Delta_i+s_i) = {mn['continuous']:.6f}",
        f"  ||z - 1 z_0||: max {le['max']:.6g}, final {le['final']:.6g}",
        ("  ideal-network theorem (it assumes zero delay): " if "violations_network" in summary
         else "  audit: ")
        + f"eq:sampled_local {v['sampled']}, eq:actual_local {v['continuous']}, "
        f"s_i <= sbar_i {v['s_bound']}, eq:leader_result {v['leader_bound']} violations"
        + (f", {barrier} broken barriers" if barrier else "") + " -> "
        + ("all bounds held" if held else "BOUNDS VIOLATED"),
    ]
    if "violations_network" in summary:
        lines.append(_network_verdict(summary, barrier))
    broken = [f for f in summary.get("faults", []) if f["kind"] == "barrier"]
    for f in broken[:10]:
        lines.append(f"  barrier broken: node {f['node']} at t = {f['t_sim']:.6g} s, xi = "
                     f"{f['xi']:.6g} ({f['at']}); s_i raised to {f['s_raised']:.6g} (|xi| = 0.9)")
    if barrier > 10:
        lines.append(f"  ... and {barrier - 10} more broken barriers (summary: faults)")
    return "\n".join(lines)


def verdicts(summary: dict) -> tuple[bool, bool | None]:
    """(the ideal-network theorem held, the network-aware certificate held or
    None when the run has no network verdict): no violation, no broken
    barrier and, under a declared budget, no sample outside it."""
    barrier = summary.get("barrier_faults", {}).get("total", 0)
    ideal = all(n == 0 for n in summary["violations"].values()) and not barrier
    if "violations_network" not in summary:
        return ideal, None
    outside = sum((summary["network"].get("outside_budget") or {}).values())
    return ideal, (all(n == 0 for n in summary["violations_network"].values()) and not barrier
                   and not outside)


def _network_verdict(summary: dict, barrier: int) -> str:
    net, v = summary["network"], summary["violations_network"]
    if net["source"] == "budget":
        b = net["budget"]
        what = (f"budget D {b['delay_bound'] * 1e3:.4g} ms, J {b['jitter'] * 1e3:.4g} ms, "
                f"L {b['max_losses']}" + (", per edge in the JSON" if "edges" in b else ""))
    else:
        what = (f"measured D {net['delay_max'] * 1e3:.4g} ms, J {net['jitter_max'] * 1e3:.4g} ms, "
                f"L {net['losses_max_consecutive']}")
    out = net.get("outside_budget") or {}
    outside = sum(out.values())
    held = verdicts(summary)[1]
    return (f"  network-aware certificate ({what}; docs/network.md): eq:sampled_local "
            f"{v['sampled']}, eq:actual_local {v['continuous']}, s_i <= sbar_i^net {v['s_bound']}, "
            f"eq:leader_result {v['leader_bound']} violations"
            + (f", {outside} samples outside the budget (delay {out['delay']}, losses "
               f"{out['losses']})" if outside else "")
            + (f", {barrier} broken barriers" if barrier else "") + " -> "
            + ("all bounds held" if held else "BOUNDS VIOLATED"))


def _fmt(x) -> str:
    if x is None:
        return "-"
    return f"{x:.6g}"



def _ms(x) -> str:
    return "-" if x is None else f"{x * 1e3:.3f} ms"


def _link_models(inj: dict) -> str:
    return (f"delay {inj['delay']:g} s, jitter {inj['jitter']:g} s, loss {inj['loss']:g}"
            + "".join(f"; {e}: delay {d:g} s, jitter {j:g} s, loss {p:g}"
                      for e, (d, j, p) in inj.get("edges", {}).items()))


def format_injected(summary: dict) -> str:
    """simulate over an injected network: the model and what became of the
    samples sent after t = 0 (api.network_summary)."""
    inj = summary["injected"]
    return (f"  injected per edge: {_link_models(inj)} (seed {inj['seed']}); samples after t = 0: "
            f"{summary['delivered']} applied, {summary['in_flight']} held past the horizon, "
            f"{summary['lost_injected']} lost by it")


def format_emulation(summary: dict) -> str:
    """The emulation's own lines under the summary table: the run, the
    injected model and what it lost, the measured latency (wall clock only),
    per-edge delivery and the packets dropped as malformed.

    Words used in one sense only: *lost* samples were drawn away by the
    injected loss model; *missing* ones were sent but neither received, nor
    held past the horizon, nor lost; *dropped* packets were rejected on
    arrival (malformed, forged, replayed)."""
    lat, lag = summary["latency"], summary["lag"]
    inj = summary["injected"]
    edges = summary["edges"]
    lost = summary.get("lost_injected", 0)
    per_edge_loss = all("lost_injected" in v for v in edges.values())
    missing = {}
    for e, v in edges.items():
        n = v["sent"] - v["received"] - v.get("in_flight", 0) - v.get("lost_injected", 0)
        if n:
            missing[e] = n
    held = sum(v.get("in_flight", 0) for v in edges.values())
    received = sum(v["received"] for v in edges.values())
    model = _link_models(inj)
    lines = [
        f"  run '{summary['run']}': complete {summary['complete']}, reached t = "
        f"{summary['t_reached']:.6g} s",
        f"  injected per edge: {model} (seed {inj['seed']}); {lost} samples lost by it",
    ]
    if summary.get("mode") != "virtual":     # on the virtual clock nothing is measured
        sim = summary.get("latency_sim", {})
        lines.append(
            f"  network latency (wall): p50 {_ms(lat['p50'])}, p99 {_ms(lat['p99'])}, "
            f"max {_ms(lat['max'])}"
            + (f" (simulated p50 {_ms(sim['p50'])}, p99 {_ms(sim['p99'])})"
               if sim.get("p50") is not None else "")
            + f";  lag behind the wall clock (worst agent): p99 {_ms(lag['p99'])}, "
            f"max {_ms(lag['max'])}")
    if not missing:
        delivery = f"every broadcast received ({received}), held past the horizon ({held})"
        delivery += f" or lost by the injected loss ({lost})"
    elif not per_edge_loss and lost and sum(missing.values()) == lost:
        delivery = (f"every broadcast received ({received}) or held past the horizon ({held}), "
                    f"but for {lost} lost by the injected loss (counted per receiver, not per edge)")
    else:
        beyond = "" if per_edge_loss else f", {lost} of them possibly lost by the injected loss"
        delivery = (f"{sum(missing.values())} MISSING (sent, but neither received, held past the "
                    f"horizon nor lost by the injected loss{beyond}): "
                    + ", ".join(f"{e} {n}" for e, n in missing.items()))
    dropped = summary["dropped_packets"]
    lines += [
        f"  delivery per edge: {delivery}",
        "  dropped packets (malformed, forged or replayed, rejected on arrival): "
        + (", ".join(f"{k} {n}" for k, n in sorted(dropped.items())) if dropped else "none"),
    ]
    tel = summary.get("telemetry") or {}
    if tel.get("rows_missing") or tel.get("rows_rejected") or tel.get("incomplete_instants"):
        # telemetry goes at low priority with congestion control DROP (transport/zenoh.py)
        missing = (f"{tel['rows_missing']} of {tel['rows_announced']} rows announced never arrived "
                   "(low priority, congestion control DROP: shed under load, or still on the way "
                   "when the monitor stopped waiting); " if tel.get("rows_missing") else "")
        if tel.get("rows_rejected"):
            missing += (f"{tel['rows_rejected']} rows arrived off the grid and were refused "
                        "(dropped packets: telemetry_out_of_range); ")
        lines.append(f"  telemetry: {missing}the audit left out {tel.get('incomplete_instants', 0)} "
                     "grid instants that some node did not report")
    return "\n".join(lines)


def wrote(paths) -> str:
    """The 'wrote ...' line after a command's output files (stdout ones left out)."""
    files = [str(p) for p in paths if p not in (None, "-")]
    return f"  wrote {', '.join(files)}" if files else ""



def format_replay(out: dict) -> str:
    """``ppcnet replay``: per node the run's broadcasts against its exact core's."""
    lines = [f"replay of {out['log']}: every node's exact core fed the samples it applied",
             f"  {'node':>4} {'tx run':>7} {'tx exact':>8} {'trigger error p50':>18} {'p99':>10} "
             f"{'max [s sim]':>12} {'value dev max':>14} {'state dev max':>14}"]
    for q, v in out["nodes"].items():
        if not v["replayed"]:
            lines.append(f"  {q:>4} not replayed: {v['why']}")
            continue
        te = v["trigger_error"]
        lines.append(f"  {q:>4} {v['tx_emulated']:>7} {v['tx_exact']:>8} {_fmt(te['p50']):>18} "
                     f"{_fmt(te['p99']):>10} {_fmt(te['max']):>12} "
                     f"{_fmt(v['value_deviation_max']):>14} "
                     f"{_fmt(v.get('state_deviation_max')):>14}")
    net = out["network"]
    lines.append("  (value dev: broadcast values, the states at the triggers; state dev: the "
                 "recorded states on the telemetry grid against the exact ones"
                 + ("" if out.get("recording") else "; no recording.rrd here: not computed") + ")")
    lines += [f"  network (broadcast instant to application instant, simulated): delay max "
              f"{net['delay_max'] * 1e3:.4g} ms, jitter max {net['jitter_max'] * 1e3:.4g} ms, "
              f"longest loss run {net['losses_max_consecutive']} (per edge: --json)",
              "  (broadcasts carry their exact crossing instants on every clock: the emulator's "
              "timing shows in the network's delays, not here; an error here is a core that did "
              "not follow the protocol given its inputs)"]
    return "\n".join(lines)


def format_communication(c: dict) -> str:
    """simulate --baseline: the 'communication' block (baseline.compare) as text."""
    kind, et, base = c["baseline"], c["event_triggered"], c[c["baseline"]]
    if kind == "continuous":
        sent = "continuous: every neighbour's state always known"
    else:
        saved, period = c["transmissions_saved"], c["period"]
        if isinstance(period, dict):      # the default: node q every horizon / tx_q
            finite = [p for p in period.values() if p is not None]
            never = [q for q, p in period.items() if p is None]
            every = ("node q every horizon / tx_q" + (
                f" ({min(finite):.6g} to {max(finite):.6g} s)" if finite else "") + (
                f"; never after t = 0: node {', '.join(never)}" if never else ""))
        else:
            every = f"every {period:.6g} s"
        frac = ("" if c["saved_fraction"] is None else
                f", {100 * c['saved_fraction']:.1f} % of the periodic")
        sent = f"periodic {every}: {base['transmissions']} (saved {saved}{frac})"
    cp = c["certified_periodic"]
    cert = "" if cp["transmissions"] is None else (
        f"; the periodic schedule of the same certificate (every node at tau_q): "
        f"{cp['transmissions']:.4g} (saved {cp['saved']:.4g})")
    v = base["violations"]
    return "\n".join([
        f"  communication: event-triggered {et['transmissions']} transmissions; {sent}{cert}",
        f"  performance, event-triggered vs {kind}: |e_i|/rho_i RMS {et['rms_error_over_rho']:.6g} vs "
        f"{base['rms_error_over_rho']:.6g}, max over the second half "
        f"{et['late_max_error_over_rho']:.6g} vs {base['late_max_error_over_rho']:.6g}; "
        f"max |ehat_i|/(rho_i+s_i) {et['max_normalized']['sampled']:.6g} vs "
        f"{base['max_normalized']['sampled']:.6g}",
        f"  {kind}: {base['barrier_faults']} broken barriers; violations: eq:sampled_local "
        f"{v['sampled']}, eq:actual_local {v['continuous']}, s_i <= sbar_i {v['s_bound']}, "
        f"eq:leader_result {v['leader_bound']}"])
