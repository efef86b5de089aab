"""The one rewriter (estimators/rewrite.py): the streaming closures are the step functions, inlined.
It folds the flags and inlines kalman_step into the plain wrappers of kalman_equations.py (and
the matched filter's two step functions into its wrapper, kalman_step into the model-aided step),
and the result gives the bits of those wrappers run as written (calling the functions), for every
variant; each rule is broken once below."""

import math

import numpy as np
import pytest

from tiltfusion.estimators import kalman_equations as ke
from tiltfusion.estimators.kalman import stream_factory
from tiltfusion.estimators.rewrite import SpecializeError, compile_for_numba, inline_body, specialize
from tiltfusion.reference import noisy_log

VARIANTS = [(fo, prev, ad) for fo in (False, True) for prev in (False, True) for ad in (False, True)]
STATE0 = (1.0, 0.5, 100.0, 0.0, 25.0, 0.0)
CONSTS = (1.0 / 12.0, 3.0, 0.01, 0.003)  # inv_T, drift_target, q_angle, q_drift


def _plain(first_order, use_prev, adaptive):
    inv_T = CONSTS[0] if first_order else 0.0
    if adaptive:
        return ke.make_adaptive_update(*STATE0, inv_T, *CONSTS[1:], 0.16, 10.83, first_order, use_prev)
    return ke.make_update(*STATE0, inv_T, *CONSTS[1:], 0.16, first_order, use_prev)


def _fast(first_order, use_prev, adaptive):
    inv_T = CONSTS[0] if first_order else 0.0
    make = stream_factory(first_order, use_prev, adaptive)
    return make(*STATE0, inv_T, *CONSTS[1:], 0.16, *((10.83,) if adaptive else ()))


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: "fo%d-prev%d-adaptive%d" % v)
def test_specialised_closure_gives_the_bits_of_the_wrapper_calling_kalman_step(variant):
    t, gyro, incl, extra = noisy_log(seed=7, n=2000)
    dts = np.diff(t, prepend=t[0]).tolist()
    (u1, get1, _), (u2, get2, _) = _plain(*variant), _fast(*variant)
    more = [(x,) for x in extra.tolist()] if variant[2] else [()] * len(t)
    a = [u1(g, i, d, *x) for g, i, d, x in zip(gyro.tolist(), incl.tolist(), dts, more)]
    b = [u2(g, i, d, *x) for g, i, d, x in zip(gyro.tolist(), incl.tolist(), dts, more)]
    np.testing.assert_array_equal(np.array(a), np.array(b))  # nan where nan: no reading
    assert get1() == get2()
    # None, ints and numpy numbers take the slow path of the check, with the same result
    assert u1(np.float64(1.5), None, 1) == u2(np.float64(1.5), None, 1)


def test_flags_are_folded_and_the_step_is_inlined():
    rw = stream_factory(False, False).source
    fo = stream_factory(True, True).source
    gated = stream_factory(False, False, True).source
    for src in (rw, fo, gated):
        assert "kalman_step(" not in src and "first_order" not in src and "use_prev" not in src
        assert "gated" not in src and "MAX_READING" not in src
    assert "p01 = p01_dt" in rw and "a *" not in rw and "inv_T *" not in rw  # a = 1 multiplies nothing
    assert "a = 1.0 / (1.0 + dt * inv_T)" in fo and "dt * (gyro_prev - drift)" in fo and "a = 1.0\n" not in fo
    assert "chi2_gate" in gated and "chi2_gate" not in rw


def test_the_batch_loops_are_one_loop_with_their_flags_folded():
    from tiltfusion.estimators import kalman

    def code(**flags):  # the copy's source without its docstring
        src = kalman._loop_copy(**flags).source
        return src[src.index('"\n') + 2:]

    plain = code(first_order=False, use_prev=False, **kalman._PLAIN, **kalman._NOT_RECORDED)
    record = code(first_order=True, use_prev=False, record=True, steps_given=False, full=True, **kalman._PLAIN)
    adaptive = code(first_order=True, use_prev=True, adaptive=True, full=True, **kalman._NOT_RECORDED)
    for src in (plain, record, adaptive):
        assert "kalman_step(" not in src and "next_dt(" not in src and "if record" not in src
        assert "if adaptive" not in src and " if adaptive else " not in src
    # the pointer loop reads no record, adaptive or smoother argument: its signature is the native one
    assert "prior" not in plain and "p01_out" not in plain and "extra" not in plain and "chi2_gate" not in plain
    assert "if full:" in plain and "if full:" not in record and "if steps_given" not in record
    assert "prior[i, 0]" in record and record.count("k0_kalman_step = p00 / s") == 1  # two steps a sample
    assert "r + extra[i]" in adaptive and "chi2_gate" in adaptive and "prior" not in adaptive


def test_folding_keeps_python_semantics():
    def f(x, flag, other):
        u = flag and x  # True and x is x
        v = x and flag  # x and True: True when x is truthy, x otherwise (not folded to x)
        w = other or x
        z = 2.0 * 1.0 * x if flag else -x
        return u, v, w, z

    def g(x):
        a, b, c, d = f(x, True, False)
        return a, b, c, d

    fast = specialize(g, inline={"f": f})
    for x in (0.0, 3.0):
        assert fast(x) == g(x)
    assert "if" not in fast.source and "1.0" not in fast.source


def test_inlining_keeps_arguments_the_body_overwrites():
    def step(a, b):
        b = b + 1.0  # the parameter b is written, the caller's b is not
        a = a * b
        return a, b

    def caller(a, b):
        c = b
        a, c = step(a, b)  # b is read-only for the caller: it must not change
        return a, b, c

    fast = specialize(caller, inline={"step": step})
    assert fast(2.0, 3.0) == caller(2.0, 3.0) == (8.0, 3.0, 4.0)
    assert "step(" not in fast.source


def test_refuses_what_it_cannot_inline():
    def two_returns(x):
        if x:
            return x
        return -x

    def caller(x):
        y = two_returns(x)
        return y

    with pytest.raises(SpecializeError, match="one return"):
        specialize(caller, inline={"two_returns": two_returns})

    def const_assigned(flag):
        flag = 1.0
        return flag

    with pytest.raises(SpecializeError, match="constant"):
        specialize(const_assigned, {"flag": True})


def test_kalman_step_random_walk_flag_changes_no_bit():
    """first_order=False only leaves out operations that are exact with inv_T = 0."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.normal(size=9) * [5, 1, 3, 0.5, 2, 4, 4, 5, 0.02]
        args = (x[0], x[1], abs(x[2]), x[3], abs(x[4]), x[5], x[6], x[7], abs(x[8]), 0.0, 2.0, 0.01, 0.003, 0.1)
        for prev in (False, True):
            assert ke.kalman_step(*args, prev, True) == ke.kalman_step(*args, prev, False)
    assert math.isnan(ke.kalman_step(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, math.nan, 0.01, 0.0, 0.0, 0.01, 0.01,
                                     0.1, False)[5])


def test_inlining_keeps_an_argument_the_body_overwrites_through_a_local():
    def step(u):
        y = u * 2.0  # a local of the caller's name, written before u is read again
        z = u + 1.0
        return y, z

    def caller(y):
        y, z = step(y)
        return y, z

    fast = specialize(caller, inline={"step": step})
    assert fast(3.0) == caller(3.0) == (6.0, 4.0)


def test_a_copy_is_replaced_only_while_its_source_stays():
    def f(y, flag):
        x = y  # y changes below: x must keep the old value
        y = y + 1.0
        z = y  # nothing changes y after this: z is y
        if flag:
            z = z * 2.0
        return x, y, z

    fast = specialize(f, {"flag": False})
    assert fast(1.0) == f(1.0, False) == (1.0, 2.0, 2.0)
    assert "x = y" in fast.source and "z = y" not in fast.source


def test_dropping_a_defaulted_flag_keeps_the_other_defaults_in_place():
    def f(x, scale=2.0, flag=False, offset=0.5, *, gated=True, shift=0.0):
        y = x * scale + offset + shift
        if flag:
            y = -y
        if gated:
            y = y + 10.0
        return y

    fast = specialize(f, {"flag": True, "gated": False})
    # the old rewriter kept all three defaults for (x, scale, offset): scale took flag's False
    assert fast(3.0) == f(3.0, flag=True, gated=False) == -6.5
    assert fast(3.0, 1.0, shift=1.0) == f(3.0, 1.0, True, shift=1.0, gated=False) == -4.5
    with pytest.raises(TypeError):
        fast()  # x has no default
    with pytest.raises(TypeError):
        fast(3.0, gated=True)  # a folded keyword-only flag is gone from the signature


def test_nested_tuple_targets_take_a_nested_return():
    def step(a, b, c):
        a = a + c  # the state ...
        b = b * c
        return (a, b), (a - b, c)  # ... and the outputs, as the matched step returns them

    def caller(a, b):
        (a, b), (d, e) = step(a, b, 2.0)
        return a, b, d, e

    fast = specialize(caller, inline={"step": step})
    assert fast(1.0, 3.0) == caller(1.0, 3.0) == (3.0, 6.0, -3.0, 2.0)
    assert "step(" not in fast.source

    def flat(a, b):
        a, b, d, e = step(a, b, 2.0)  # the shape differs from the return's
        return a, b, d, e

    with pytest.raises(SpecializeError, match="returns"):
        specialize(flat, inline={"step": step})


def test_comparisons_on_literals_are_folded():
    def f(x, sine, hold):
        if sine != 0.0:
            x = x * 2.0
        if hold == 0.0:
            x = x + 1.0
        y = x if sine < hold else -x
        return x, y

    for sine, hold in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):
        fast = specialize(f, {"sine": sine, "hold": hold})
        assert fast(3.0) == f(3.0, sine, hold)
        assert "if" not in fast.source and "sine" not in fast.source and "hold" not in fast.source


def test_the_c_source_keeps_the_comments_and_inlines_the_calls():
    """export-c translates inline_body's text: the model-aided step with kalman_step inlined, the
    comments of both kept (they become the C's comments)."""
    from tiltfusion.estimators.model_aided_step import model_aided_step

    body = inline_body(model_aided_step, inline={"kalman_step": ke.kalman_step})
    assert "kalman_step(" not in body and "return" not in body and '"""' not in body
    assert "# the gyro's rate filter (w, w'): theta'' is w'" in body  # the step's own comment
    assert "# implausible (NIS above the gate): raise r until the NIS is at the gate" in body  # kalman_step's
    assert "if first_order" not in body and "if gated" not in body  # the flags the call gives, folded
    compile(body, "<body>", "exec")


def test_numba_copies_are_named_by_their_code_and_their_callees():
    """The disk cache keys a loop by its file; its name carries a hash of its own code and of its
    callees', so the same code gets the same name in every process and a changed callee a new one."""
    def callee(x):
        return x + 1.0

    def other(x):
        return x + 2.0

    def loop(x):
        return x

    a = compile_for_numba(loop, depends=(callee,))
    assert a.__name__ == compile_for_numba(loop, depends=(callee,)).__name__ != loop.__name__
    assert compile_for_numba(loop, depends=(other,)).__name__ != a.__name__
    assert a(2.0) == 2.0


def test_matched_closure_gives_the_bits_of_its_wrapper_run_as_written():
    """MatchedFilter's streaming update: make_update calling the two step functions, and its
    specialised copy (both inlined, the optional parts' flags folded where off), sample by sample."""
    from tiltfusion.estimators import matched
    from tiltfusion.estimators.matched import MatchedParams
    from tiltfusion.reference.matched import EVERY_BRANCH, matched_log

    t, gyro, incl = matched_log(3, n=1500)
    dts = np.diff(t, prepend=t[0]).tolist()
    plain = MatchedParams(q_angle=1e-3, q_drift=1e-4, incl_var=0.05, incl_corr_s=0.2, incl_lag_s=0.05)
    for p in (EVERY_BRANCH, plain, EVERY_BRANCH.replace(sine_law=False, held_readings=False)):
        u1, get1, _ = matched.make_update(*p.initial_state(), *p.constants())
        u2, get2, _ = matched._stream_update(p.initial_state(), p.constants())
        a = [u1(g, z, d) for g, z, d in zip(gyro.tolist(), incl.tolist(), dts)]
        b = [u2(g, z, d) for g, z, d in zip(gyro.tolist(), incl.tolist(), dts)]
        np.testing.assert_array_equal(np.array(a), np.array(b))
        assert get1() == get2()
    assert "matched_predict" not in u2.__code__.co_names and "matched_update" not in u2.__code__.co_names


def _run_rewritten(fn, inline):
    from tiltfusion.estimators.rewrite import _source, rewritten

    ns = dict(fn.__globals__)
    exec(_source(rewritten(fn, inline=inline, c_locals=True)), ns)
    return ns[fn.__name__]


def test_c_locals_inlining_renames_a_local_an_argument_reads():
    """flatten's rule (C's function-level locals, for the 3-D step): parameters are replaced by the
    arguments themselves; a callee's local that an argument reads (the caller's a in 2 + a) gets
    a name of its own, so the argument keeps the caller's value."""
    def scale(buf, j, v):
        a = v * 2.0  # a local of the name the caller's argument reads
        buf[j] = a + j
        return a

    def caller(buf):
        out = 0.0
        for a in range(3):
            out = out + scale(buf, 2 + a, buf[a])
        return out

    def caller_stmt(buf):
        total = 0.0
        for a in range(3):
            r = scale(buf, 2 + a, buf[a])
            total = total + r
        return total

    fast = _run_rewritten(caller_stmt, {"scale": scale})
    x1, x2 = [1.0, 2.0, 3.0, 0.0, 0.0], [1.0, 2.0, 3.0, 0.0, 0.0]
    assert fast(x1) == caller_stmt(x2) and x1 == x2
    assert caller(list(x2))  # the plain one runs too


def test_c_locals_inlining_refuses_what_a_call_would_not_do():
    def writes_param(u):
        u = u + 1.0
        return u

    def writes_element(buf, v):
        buf[0] = 2.0
        return v

    def caller(buf):
        a = writes_param(buf[1])
        return a

    def caller2(buf):
        b = writes_element(buf, buf[0])
        return b

    with pytest.raises(SpecializeError, match="its parameter"):
        _run_rewritten(caller, {"writes_param": writes_param})
    with pytest.raises(SpecializeError, match="an element it writes"):
        _run_rewritten(caller2, {"writes_element": writes_element})
