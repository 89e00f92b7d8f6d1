"""The operator's hand as the jobs read it from |f_ope|."""

from services.job.hand import OperatorHand


def test_a_push_grabs_and_a_quiet_release_s_lets_go():
    hand = OperatorHand(guide_force=5.0, release_s=0.5)
    assert hand.update(0.0, 2.0) == "" and not hand.leading           # a brush below guide_force
    assert hand.update(0.1, 8.0) == "grabbed" and hand.leading
    assert hand.update(0.2, 9.0) == ""
    assert hand.update(0.3, 1.0) == "" and hand.leading               # quiet, not yet long enough
    assert hand.update(0.6, 7.0) == ""                                # pushes again: the clock restarts
    assert hand.update(0.7, 0.0) == "" and hand.update(1.1, 0.0) == ""
    assert hand.update(1.2, 0.0) == "released" and not hand.leading   # 0.5 s quiet since 0.7 s
    assert hand.update(1.3, 0.0) == ""
