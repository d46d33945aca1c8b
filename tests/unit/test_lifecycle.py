"""companion.lifecycle: processes that always end (issue 13 item 4, row 4); pure parts."""

import pytest

from companion import lifecycle as L


def test_run_guarded_one_line_error_and_cleanups():
    seen = []
    L.register_cleanup(lambda: seen.append("closed"))
    code = L.run_guarded("companion 0", lambda: (_ for _ in ()).throw(ValueError("--uav-id 0\nnot in scenario")))
    assert code == L.EXIT_FAILED and seen == ["closed"]


def test_die_with_parent_refuses_a_gone_parent():
    with pytest.raises(L.ParentGone):
        L.die_with_parent(2 ** 22 + 12345)      # above pid_max on this kind of system: no such process

