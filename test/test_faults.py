"""The fault-injection suite (``dnc_mpc_ros/faults``), one test per case.

Each case is multi-process and launch-free: the nodes under test are child processes in the
case's own ROS domain (``DNC_MPC_FAULT_DOMAINS``, default 51-101, a domain whose ports are
taken is skipped), on loopback, every wait bounded by the case's timeout, every process
stopped (SIGINT, then SIGKILL) when the case ends. What each case injects and expects, and
the table of a full run, are in docs/faults.md and ``dnc-mpc faults --list``.

By default the representative subset runs (the cases marked ``quick``, the same set as
``dnc-mpc faults --quick``); ``DNC_MPC_FAULTS=all`` runs every case (as ``dnc-mpc faults``
does). The closed-loop cases measure their undisturbed reference once per session and rig
configuration (:func:`~dnc_mpc_ros.faults.rigs.undisturbed_reference`).
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from dnc_mpc_ros.faults.cases import BY_NAME, CASES
from dnc_mpc_ros.faults.harness import domain_range, pick_domain, run_case, warm_design

pytestmark = pytest.mark.faults   # the fault suite: make test, not make check

SELECTED = list(CASES) if os.environ.get('DNC_MPC_FAULTS') == 'all' else [
    c for c in CASES if c.quick]
_NEXT = {'index': 0}


@pytest.fixture(scope='module', autouse=True)
def stored_design():
    """The controller design in this session's store (test/conftest.py's cache dir), once:
    the nodes of every case then configure in about a second."""
    warm_design()


@pytest.mark.parametrize('case', SELECTED, ids=[c.name for c in SELECTED])
def test_fault(case, tmp_path):
    domains = domain_range()
    domain = pick_domain(domains, _NEXT['index'])
    _NEXT['index'] = domains.index(domain) + 1
    outcome = run_case(case, domain, tmp_path / case.name)
    if not outcome.passed:
        pytest.fail(f'{case.name} ({case.fault}); expected: {case.expected}; observed: '
                    f'{outcome.observed} (logs: {outcome.workdir})', pytrace=False)


def test_a_relative_case_directory_holds_the_cases_bag(tmp_path, monkeypatch):
    """``dnc-mpc faults`` writes under a relative ``runs/faults_<time>`` by default, and the
    case's processes run in the case's directory: every path they get must still name that
    directory (a relative one named a directory inside it, and no bag was found)."""
    monkeypatch.chdir(tmp_path)
    domains = domain_range()
    domain = pick_domain(domains, _NEXT['index'])
    _NEXT['index'] = domains.index(domain) + 1
    outcome = run_case(BY_NAME['state_velocity'], domain, Path('runs') / 'state_velocity')
    assert outcome.passed, outcome.observed
    assert (tmp_path / 'runs' / 'state_velocity' / 'bag' / 'metadata.yaml').is_file()
    assert not (tmp_path / 'runs' / 'state_velocity' / 'runs').exists()


def test_the_cases_domains_stay_at_or_below_101_and_apart_from_the_sessions(monkeypatch):
    """The default range lies above the sessions' random ids (1..50) and at most 101 (higher
    ids' ports are ephemeral); a range above 101 is refused naming why; a case never takes
    the caller's own domain."""
    from dnc_mpc_ros.domain_id import DOMAIN_ID_RANGE
    monkeypatch.delenv('DNC_MPC_FAULT_DOMAINS', raising=False)
    domains = domain_range()
    assert min(domains) > DOMAIN_ID_RANGE[1] and max(domains) <= 101
    with pytest.raises(ValueError, match='ephemeral'):
        domain_range('150-199')
    assert domain_range('101') == [101]
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domains[0]))
    assert pick_domain(domains[:2], 0) == domains[1]
