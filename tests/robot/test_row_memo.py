"""robot.collision.row_memo: rows by (tag, configuration), copied in and out, bounded."""

from __future__ import annotations

import numpy as np

from robot.collision.row_memo import RowMemo


def test_known_rows_are_filled_and_unknown_ones_returned_with_their_keys():
    memo = RowMemo(limit=10)
    qb = np.arange(21, dtype=float).reshape(3, 7)
    out = np.full((3, 2), -1.0)
    todo = memo.fill(qb, out, "a")
    assert [i for i, _ in todo] == [0, 1, 2] and (out == -1).all()
    row = np.array([1.0, 2.0])
    memo.put(todo[1][1], row)
    row[:] = 9.0  # the memo holds a copy
    out = np.zeros((3, 2))
    assert [i for i, _ in memo.fill(qb, out, "a")] == [0, 2] and out[1].tolist() == [1.0, 2.0]
    assert [i for i, _ in memo.fill(qb, np.zeros((3, 2)), "b")] == [0, 1, 2]  # another tag: another row


def test_the_memo_empties_once_it_holds_more_than_its_limit():
    memo = RowMemo(limit=2)
    qb = np.arange(28, dtype=float).reshape(4, 7)
    for i, key in memo.fill(qb, np.zeros((4, 1)), 0):
        memo.put(key, np.array([float(i)]))
    assert len(memo) == 4
    assert len(memo.fill(qb[:1], np.zeros((1, 1)), 0)) == 1 and len(memo) == 0  # over the limit: emptied first
    memo.put((0, qb[0].tobytes()), np.array([5.0]))
    memo.clear()
    assert len(memo) == 0
