"""The suite's XLA flags (tests/suite_flags.py): the quick-compile flags where XLA knows them,
the long-standing ones where it does not."""

from suite_flags import DEVICE_FLAGS, QUICK_COMPILE_FLAGS, suite_xla_flags, xla_accepts


def test_an_unknown_flag_is_refused_and_the_suite_falls_back():
    assert not xla_accepts("--xla_no_such_flag_for_epoch_jax=1")
    every = suite_xla_flags(accepts=lambda flags: True).split()
    assert every == [*DEVICE_FLAGS, *QUICK_COMPILE_FLAGS]
    seen = []
    fallback = suite_xla_flags(accepts=lambda flags: seen.append(flags) or False).split()
    assert seen == [" ".join(every)]
    assert fallback == [*DEVICE_FLAGS, QUICK_COMPILE_FLAGS[0]]
