"""The figures of ``dnc-mpc run``: the closed loop (the analogue of the paper's Fig. 3) and the
solve time and deadline margin per strategy. Pure functions of the results' dicts (what
``system_run.run_one`` returns); matplotlib only, no ROS."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dnc_mpc_ros.modes import Mode

#: line styles per strategy, in order: distinct dashes and widths so that strategies that
#: overlap (they often do within a line width) stay visible; the reference, centralized, is
#: drawn first, thick and light, under the others
STYLES = [dict(color='0.55', lw=3.2, ls='-'), dict(color='tab:blue', lw=1.4, ls='--'),
          dict(color='tab:orange', lw=1.4, ls='-.'), dict(color='tab:green', lw=1.6, ls=':'),
          dict(color='tab:red', lw=1.1, ls=(0, (5, 1, 1, 1))),
          dict(color='tab:purple', lw=1.1, ls=(0, (1, 1)))]


def _save(fig, path: Path) -> Path:
    """Lay ``fig`` out, write it to ``path`` (its folder made) and close it."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _ordered(results: Sequence[dict]) -> list[dict]:
    """Centralized first (drawn underneath), then the run order."""
    return sorted(results, key=lambda r: r.get('mode') != Mode.CENTRALIZED)


def _shade_disturbances(ax, disturbances: Sequence[tuple[float, float, str]]) -> None:
    for start, end, _ in disturbances:
        if end > start:
            ax.axvspan(start, end, color='0.85', alpha=0.6, lw=0, zorder=0)
        else:
            ax.axvline(start, color='0.5', lw=0.8, ls=':', zorder=0)


def scenario_disturbances(scenario) -> list[tuple[float, float, str]]:
    """``(start, end, label)`` of a scenario's disturbances, s: its yaw-moment pulses, and the
    intervals in which a friction step holds the road friction away from nominal (to the next
    step, or the end)."""
    out = [(p.start, p.start + p.duration, f'yaw moment {p.moment:g} N m')
           for p in scenario.yaw_moment_pulses]
    steps = list(scenario.friction_steps)
    for i, f in enumerate(steps):
        if f.mu_scale != 1.0:
            end = steps[i + 1].time if i + 1 < len(steps) else scenario.duration
            out.append((f.time, end, f'friction x{f.mu_scale:g}'))
    return sorted(out)


def plot_closed_loop(results: Sequence[dict], path: Path,
                     disturbances: Sequence[tuple[float, float, str]] = (),
                     torque_limit: float | None = None, title: str = '') -> Path:
    """States (velocity, sideslip, yaw rate) and the four wheel torques against time, with the
    steady-state references, the torque limits (default: the motors') and the disturbances;
    one line per strategy."""
    if torque_limit is None:
        from dnc_mpc_ros.settings import shipped_torque_limit
        torque_limit = shipped_torque_limit()
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from dnc_mpc_ros.interface import WHEELS
    fig, ax = plt.subplots(4, 2, figsize=(12, 9), sharex=True)
    state_axes = [ax[0, 0], ax[1, 0], ax[2, 0]]
    torque_axes = [ax[0, 1], ax[1, 1], ax[2, 1], ax[3, 1]]
    labels = ['vehicle speed $V$ (m/s)', r'sideslip angle $\beta$ (deg)',
              r'yaw rate $\dot\psi$ (deg/s)']
    scale = [1.0, np.degrees(1.0), np.degrees(1.0)]
    ref = next((r for r in results if r.get('x_ss')), None)
    for a in state_axes + torque_axes:
        _shade_disturbances(a, disturbances)
    for i, r in enumerate(_ordered(results)):
        style = STYLES[i % len(STYLES)]
        t = np.asarray(r['t']) - (r['t'][0] if r['t'] else 0.0)
        for a, key, k in zip(state_axes, ('V', 'beta', 'yaw_rate'), scale):
            a.plot(t, np.asarray(r[key]) * k, label=r['name'], **style)
        tq = np.asarray(r.get('torques') or np.zeros((0, 4)))
        if tq.size:
            # the effort of sample k+1 is the torque applied over sample k: a step from t_k
            for j, a in enumerate(torque_axes):
                a.step(t[:-1], tq[1:, j], where='post', label=r['name'], **style)
    if ref is not None:
        for a, x, k in zip(state_axes, ref['x_ss'][:3], scale):
            a.axhline(x * k, color='k', lw=0.8, ls='--', zorder=1)
        for j, a in enumerate(torque_axes):
            a.axhline(ref['u_ss'][j], color='k', lw=0.8, ls='--', zorder=1)
    for j, a in enumerate(torque_axes):
        for lim in (-torque_limit, torque_limit):
            a.axhline(lim, color='tab:red', lw=0.9, ls='-', alpha=0.7, zorder=1)
        a.set_ylabel(f'{WHEELS[j].replace("_", "-")} wheel torque (N m)', fontsize=9)
        a.set_ylim(-1.12 * torque_limit, 1.12 * torque_limit)
    for a, lab in zip(state_axes, labels):
        a.set_ylabel(lab, fontsize=9)
    for a in state_axes + torque_axes:
        a.grid(True, alpha=0.3)
    ax[3, 0].axis('off')
    handles, names = state_axes[0].get_legend_handles_labels()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    handles += [Line2D([], [], color='k', lw=0.8, ls='--'),
                Line2D([], [], color='tab:red', lw=0.9), Patch(color='0.85')]
    names += ['steady state (cornering point)', f'torque limit +-{torque_limit:g} N m',
              'disturbance (yaw-moment pulse, low-friction patch)']
    ax[3, 0].legend(handles, names, loc='center', fontsize=9, frameon=False)
    torque_axes[-1].set_xlabel('time (s)')
    state_axes[-1].set_xlabel('time (s)')
    state_axes[-1].xaxis.set_tick_params(labelbottom=True)
    fig.suptitle(title or "Closed loop of the four-wheel vehicle (cf. the paper's Fig. 3)")
    return _save(fig, path)


def plot_timing(results: Sequence[dict], path: Path) -> Path:
    """Per strategy: the controllers' solve time (median and p99 of the worst node) and the
    deadline margin (median and worst: the simulator's in real time, else the nodes' own)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = [r['name'] for r in results]
    x = np.arange(len(results))
    med, p99, m_med, m_min = [], [], [], []
    for r in results:
        st = list(r.get('solve_time_ms', {}).values())
        worst = max(st, key=lambda v: v['median']) if st else {'median': np.nan, 'p99': np.nan}
        med.append(worst['median'])
        p99.append(worst['p99'])
        margins = list(r.get('margin_ms', {}).values()) or list(
            r.get('node_margin_ms', {}).values())
        m_med.append(min((m['median'] for m in margins), default=np.nan))
        m_min.append(min((m['min'] for m in margins), default=np.nan))
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    w = 0.38
    ax[0].bar(x - w / 2, med, w, label='median')
    ax[0].bar(x + w / 2, p99, w, label='p99')
    ax[0].set_ylabel('solve time per sample, worst node (ms)')
    if any(v > 0 for v in med + p99 if np.isfinite(v)):   # the baseline solves nothing
        ax[0].set_yscale('log')
    ax[1].bar(x - w / 2, m_med, w, label='median')
    ax[1].bar(x + w / 2, m_min, w, label='worst')
    ax[1].axhline(0.0, color='tab:red', lw=0.9)
    ax[1].set_ylabel('deadline margin, worst node (ms)')
    for a in ax:
        a.set_xticks(x, names, rotation=20)
        a.grid(True, axis='y', alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle('Solve time and deadline margin per strategy')
    return _save(fig, path)


def plot_manoeuvre(results: Sequence[dict], path: Path, torque_limit: float | None = None,
                   title: str = '') -> Path:
    """A driven run: yaw rate against its reference (the car's own steady state at the
    current V and delta), sideslip, speed against the speed request, the steering angle,
    and each strategy's torques within the limits; one line per strategy."""
    if torque_limit is None:
        from dnc_mpc_ros.settings import shipped_torque_limit
        torque_limit = shipped_torque_limit()
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    deg = 180.0 / np.pi
    for i, r in enumerate(_ordered(results)):
        t = np.asarray(r['t'])
        style = STYLES[i % len(STYLES)]
        ax[0].plot(t, np.asarray(r['yaw_rate']) * deg, label=r['name'], **style)
        ax[1].plot(t, np.asarray(r['beta']) * deg, **style)
        ax[2].plot(t, r['V'], **style)
        ax[3].plot(t, np.asarray(r['delta']) * deg, **style)   # a radius driver's differs
        tq = np.asarray(r['torques'], dtype=float)
        if tq.size:
            ax[4].plot(t[:len(tq)], np.max(np.abs(tq), axis=1), **style)
        if i == 0:
            ax[0].plot(t, np.asarray(r['yaw_rate_ref']) * deg, color='k', lw=0.9,
                       ls=(0, (2, 2)), label=f"reference r(V, delta) at {r['name']}'s V")
            ax[2].plot(t, r['V_ref'], color='k', lw=0.9, ls=(0, (2, 2)), label='V_ref')
    ax[4].axhline(torque_limit, color='tab:red', lw=0.9, ls='--', label='motor limit')
    labels = ['yaw rate (deg/s)', 'sideslip (deg)', 'V (m/s)', 'steering delta (deg)',
              'largest |T_i| (N m)']
    for a, label in zip(ax, labels):
        a.set_ylabel(label)
        a.grid(True, alpha=0.3)
    ax[0].legend(fontsize=7, ncol=2)
    ax[2].legend(fontsize=7)
    ax[4].legend(fontsize=7)
    ax[-1].set_xlabel('t (s)')
    fig.suptitle(title or 'Driven manoeuvre')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_fmvss_family(rows: dict[str, dict[float, dict]], path: Path) -> Path:
    """FMVSS 126's yaw-rate ratios at COS + 1.00 s and 1.75 s against the amplitude factor k,
    one line per strategy, with the limits (35 %, 20 %)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for i, (name, cells) in enumerate(rows.items()):
        ks = sorted(k for k, c in cells.items() if 'error' not in c)
        style = dict(STYLES[i % len(STYLES)], marker='o', ms=3)
        for a, key in zip(ax, ('ratio_1_00', 'ratio_1_75')):
            a.plot(ks, [cells[k][key] for k in ks], label=name, **style)
    for a, limit, when in zip(ax, (35.0, 20.0), ('1.00', '1.75')):
        a.axhline(limit, color='tab:red', lw=0.9, ls='--', label=f'limit {limit:g} %')
        a.axhline(-limit, color='tab:red', lw=0.7, ls=':', label='the same in size')
        a.set_xlabel('amplitude factor k (amplitude k A, A: the 0.3 g angle)')
        a.set_title(f'yaw-rate ratio {when} s after completion of steer')
        a.grid(True, alpha=0.3)
    ax[0].set_ylabel('yaw-rate ratio (%)')
    ax[0].legend(fontsize=7)
    fig.suptitle('FMVSS 126 sine with dwell, per strategy')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


#: marker, colour and legend of each envelope status
ENVELOPE_STYLE = {'certified': ('o', 'tab:green', 'certified'),
                  'refused': ('X', 'tab:red', 'design refused'),
                  'no_steady_state': ('s', '0.7', 'no steady state below the limit')}


def plot_envelope(points: Sequence[dict], path: Path, title: str = '') -> Path:
    """The envelope grid over the (V, delta) plane, one marker per point by status
    (``points``: dicts with ``V``, ``delta_deg``, ``status``)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for status, (marker, colour, label) in ENVELOPE_STYLE.items():
        pts = [p for p in points if p['status'] == status]
        ax.scatter([p['V'] for p in pts], [p['delta_deg'] for p in pts], marker=marker,
                   s=70, color=colour, label=f'{label} ({len(pts)})', zorder=3)
    ax.set_xlabel('speed V, m/s')
    ax.set_ylabel('front road-wheel angle delta, deg')
    ax.grid(True, color='0.9')
    ax.legend(loc='upper right', fontsize=8)
    ax.set_title(title or 'operating envelope: the D&C design of each grid point')
    return _save(fig, path)
