"""campaign/studies/contact_probe.py reads each step's problem back from the NMPC
(BearingNmpc.last_inputs; it used to patch BearingNmpc.solve): a switch-sequence run, one
pair, step by step, with the plan margins that need the problem's parameters. About 10 s."""

from __future__ import annotations

import re
import sys

import pytest

from campaign.studies import contact_probe


def test_the_probe_prints_the_plans_margins_of_each_step(monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    monkeypatch.setattr(sys, "argv", ["contact_probe", "--agents", "5", "--seed", "18",
                                      "--pair", "0,2", "--from", "0.3", "--to", "0.4"])
    contact_probe.main()
    rows = [line for line in capsys.readouterr().out.splitlines()
            if re.match(r"\s*0\.[34]\d ", line)]
    assert len(rows) >= 3
    for row in rows:  # both sides: slot, shape, d_hat/d, then three signed margins each
        margins = re.findall(r"[+-]\d+\.\d\d", row.split("|", 1)[1])
        assert len(margins) == 6, row
