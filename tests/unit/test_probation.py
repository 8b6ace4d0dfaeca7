"""A persisted file on trial (sensorimotor.probation)."""

from sensorimotor.probation import Probation, move_aside


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_a_restore_that_ends_its_trial_is_trusted_and_one_that_does_not_is_seen(tmp_path):
    f = tmp_path / "estimator.msgpack"
    f.write_bytes(b"x")
    clock = Clock()
    trial = Probation(f, clock=clock)
    assert not trial.failed_before()
    trial.begin()
    assert (tmp_path / "estimator.msgpack.loading").exists()
    # the process dies here: the next start sees it
    assert Probation(f).failed_before()
    clock.t = Probation.TRIAL - 0.1
    trial.tick()
    assert trial.failed_before() and trial.on_trial
    clock.t = Probation.TRIAL
    trial.tick()
    assert not trial.failed_before() and not Probation(f).failed_before()
    assert not trial.on_trial


def test_moved_aside_is_kept_under_a_new_name(tmp_path):
    f = tmp_path / "s.msgpack"
    f.write_bytes(b"learnt")
    aside = move_aside(f)
    assert not f.exists() and open(aside, "rb").read() == b"learnt"
    assert move_aside(tmp_path / "missing") is None


def test_restore_reads_the_file_on_trial_or_moves_it_aside_saying_why(tmp_path):
    f = tmp_path / "s.msgpack"
    assert Probation(f).restore(lambda: None) == (False, None)  # no file: nothing tried
    f.write_bytes(b"x")
    trial = Probation(f)
    assert trial.restore(lambda: None) == (True, None) and trial.failed_before()
    # the process dies on trial; the next start moves the file aside, unread
    read = []
    restored, why = Probation(f).restore(lambda: read.append(1))
    assert not restored and read == [] and "did not survive; moved to" in why
    assert not f.exists() and not Probation(f).failed_before()
    f.write_bytes(b"x")

    def refuse():
        raise ValueError("state.type: expected 'kalman'")

    restored, why = Probation(f).restore(refuse)
    assert not restored and "not restored (ValueError: state.type" in why and not f.exists()
