import numpy as np
import pytest

from cpsmc import Compensator, ProblemError, Selection


def seq(values):
    return np.array(values, dtype=float).reshape(-1, 1)


def test_entry_selection_and_hold_last():
    comp = Compensator(M=3, m=1)
    assert comp.output(0) == (pytest.approx(np.zeros(1)), Selection.ZERO)
    comp.receive(1, seq([10, 11, 12]))
    assert [comp.output(k)[0][0] for k in (1, 2, 3)] == [10, 11, 12]
    u, selection = comp.output(5)  # delay 4 > M - 1 = 2
    assert u[0] == 12 and selection is Selection.HOLD_LAST
    assert comp.counts == {Selection.ZERO: 1, Selection.ENTRY: 3, Selection.HOLD_LAST: 1}


def test_logic_zoh_discards_older_sequences():
    comp = Compensator(M=3, m=1)
    assert comp.receive(4, seq([1, 2, 3]))
    assert not comp.receive(2, seq([7, 8, 9]))  # late and older: dropped
    assert comp.output(5)[0][0] == 2


def test_hold_mode_uses_entry_zero():
    comp = Compensator(M=3, m=1, mode="hold")
    comp.receive(0, seq([1, 2, 3]))
    assert [comp.output(k)[0][0] for k in range(5)] == [1, 1, 1, 1, 1]


def test_bad_use():
    with pytest.raises(ProblemError, match="mode = 'x' but must be 'psmc' or 'hold'"):
        Compensator(3, 1, "x")
    comp = Compensator(3, 1)
    with pytest.raises(ProblemError, match=r"sequence has shape \(2, 1\) but must be \(3, 1\)"):
        comp.receive(0, seq([1, 2]))
