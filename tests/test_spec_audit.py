"""Independent SPEC conformance audit (sections 3, 4, 5).

The references below were written from SPEC.md alone, as plain numpy / Python loops,
and are compared with the public API on seeded random inputs: interleaved and
unsorted episode ids, float32 and float64 inputs, episodes of length 1, contact at
frame 0 or never, median ties and even counts, success arrays and mappings, masks
that remove whole episodes, NaN references. Gripper values and thresholds are
dyadic where a ``<=`` boundary is exercised, so float32 and float64 arithmetic
agree and the comparisons are exact.

Where SPEC leaves a choice open, the choice tested is named ``reading`` in the code
(section 5: keep closing while a stop awaits confirmation, the moment of the
closed-without-target fault, timeout counting; section 3: gripper differences in
float32).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import zerotouch
from zerotouch import labels, metrics

Q = 1.0 / 1024  # dyadic gripper quantum: differences are exact in float32 and float64
WRENCH = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


# --------------------------------------------------------------------------------------
# Section 3 reference
# --------------------------------------------------------------------------------------


def _groups(episode_index):
    ep = np.asarray(episode_index, dtype=np.int64)
    ids = np.unique(ep)  # ascending ids; np.flatnonzero keeps time order
    return ids, [np.flatnonzero(ep == i) for i in ids]


def ref_extract_fstar(
    fz, gripper, episode_index, success=None, contact_threshold=0.2, stable_tol=1e-3,
    stable_frames=5, settle_delay=0, min_frames=5, contact=None, f32_arith=False,
):
    fz = np.asarray(fz, dtype=np.float32)
    g32 = np.asarray(gripper, dtype=np.float32)
    g = g32 if f32_arith else g32.astype(np.float64)
    tol = np.float32(stable_tol) if f32_arith else stable_tol
    if contact is None:
        contact_all = fz <= -np.float32(contact_threshold) if f32_arith else fz.astype(np.float64) <= -contact_threshold
    else:
        contact_all = np.asarray(contact, dtype=bool)
    ids, idx = _groups(episode_index)
    out = {k: [] for k in ("episode", "fstar", "eligible", "onset", "closure_end", "settle_start", "settle_end", "reason")}
    for eid, ii in zip(ids, idx):
        f, gg, cc, n = fz[ii], g[ii], contact_all[ii], len(ii)
        if success is None:
            ok = True
        elif isinstance(success, dict):
            ok = bool(success[int(eid)])
        else:
            ok = bool(np.asarray(success, dtype=bool)[ii][0])
        onset = closure = s_start = s_end = -1
        fstar, reason = math.nan, ""
        if not ok:
            reason = "unsuccessful"
        elif not cc.any():
            reason = "no_contact"
        else:
            onset = int(np.flatnonzero(cc)[0])
            for t in range(onset, n - stable_frames):  # t + stable_frames inside the episode
                if np.max(np.abs(gg[t : t + stable_frames + 1] - gg[t])) <= tol:
                    closure = t
                    break
            if closure < 0:
                reason = "never_settled"
            else:
                s_start, s_end = closure + settle_delay, n
                for u in range(s_start, n):
                    if abs(gg[u] - gg[closure]) > tol or not cc[u]:
                        s_end = u
                        break
                if s_end - s_start < min_frames:
                    reason = "window_too_short"
                else:
                    fstar = float(np.median(f[s_start:s_end]))
        for k, v in zip(out, (int(eid), fstar, reason == "", onset, closure, s_start, s_end, reason)):
            out[k].append(v)
    return out


def ref_precontact_mask(fz, episode_index, contact_threshold=0.2, contact=None):
    fz = np.asarray(fz, dtype=np.float32).astype(np.float64)
    c_all = fz <= -contact_threshold if contact is None else np.asarray(contact, bool)
    mask = np.zeros(len(fz), dtype=bool)
    for ii in _groups(episode_index)[1]:
        c = np.flatnonzero(c_all[ii])
        mask[ii[: (c[0] if len(c) else len(ii))]] = True
    return mask


def _random_episode(rng):
    n = int(rng.choice([1, 2, 3, 5, 6, 7, 8, 10, 12, 15, 20, 30]))
    ramp = int(rng.integers(0, n + 1))
    g = np.zeros(n)
    pos = float(rng.integers(0, 50)) * Q
    for t in range(n):
        if t < ramp:
            pos += float(rng.integers(1, 5)) * Q * (2 if rng.random() < 0.5 else 1)
        elif rng.random() < 0.15:
            pos += float(rng.choice([-2, 2, 3])) * Q
        g[t] = pos + (float(rng.choice([0, 0, 0, 1, -1])) * Q if t >= ramp else 0.0)
    onset = int(rng.integers(0, n + 1)) if rng.random() < 0.8 else n
    fz = rng.choice([0.0, 0.125, -0.125, 0.0625], size=n)
    level = -float(rng.integers(1, 40)) * 0.25
    for t in range(onset, n):
        fz[t] = level + float(rng.integers(-3, 4)) * 0.25  # quantised: median ties
        if rng.random() < 0.07:
            fz[t] = float(rng.choice([0.0, -0.125, -0.25]))  # contact lost / on threshold
    return fz, g


def _random_dataset(rng, n_eps):
    ids = rng.choice(np.arange(-5, 100), size=n_eps, replace=False)
    eps = [_random_episode(rng) for _ in range(n_eps)]
    owners = np.concatenate([[k] * len(e[0]) for k, e in enumerate(eps)]).astype(int)
    rng.shuffle(owners)  # interleave, keeping each episode's time order
    ptr = [0] * n_eps
    fz, g, ep = [], [], []
    for k in owners:
        fz.append(eps[k][0][ptr[k]])
        g.append(eps[k][1][ptr[k]])
        ep.append(ids[k])
        ptr[k] += 1
    return np.array(fz), np.array(g), np.array(ep, dtype=np.int64)


def _assert_labels_equal(got, exp):
    for k in ("episode", "onset", "closure_end", "settle_start", "settle_end"):
        np.testing.assert_array_equal(np.asarray(getattr(got, k)), np.asarray(exp[k], dtype=np.int64), err_msg=k)
    assert list(got.reason) == exp["reason"]
    np.testing.assert_array_equal(np.asarray(got.eligible), np.asarray(exp["eligible"]))
    np.testing.assert_array_equal(np.asarray(got.fstar, dtype=np.float64), np.asarray(exp["fstar"]))


def _random_label_kwargs(rng, ep):
    kw = {}
    if rng.random() < 0.5:
        kw["contact_threshold"] = float(rng.choice([0.25, 0.125, 0.2, 1.0]))
    if rng.random() < 0.5:
        kw["stable_tol"] = float(rng.choice([Q, 2 * Q, 1e-3, 0.0]))
    if rng.random() < 0.5:
        kw["stable_frames"] = int(rng.integers(0, 6))
    if rng.random() < 0.5:
        kw["settle_delay"] = int(rng.integers(0, 4))
    if rng.random() < 0.5:
        kw["min_frames"] = int(rng.integers(1, 6))
    u = rng.random()
    if u < 0.5:
        table = {int(i): bool(rng.random() < 0.7) for i in np.unique(ep)}
        kw["success"] = table if u < 0.25 else np.array([table[int(i)] for i in ep])
    return kw


@pytest.mark.parametrize("seed", range(4))
def test_extract_fstar_and_precontact_match_reference(seed):
    rng = np.random.default_rng(seed)
    for _ in range(150):
        fz, g, ep = _random_dataset(rng, int(rng.integers(1, 8)))
        kw = _random_label_kwargs(rng, ep)
        if rng.random() < 0.5:
            fz, g = fz.astype(np.float32), g.astype(np.float32)
        _assert_labels_equal(labels.extract_fstar(fz, g, ep, **kw), ref_extract_fstar(fz, g, ep, **kw))
        thr = kw.get("contact_threshold", 0.2)
        np.testing.assert_array_equal(
            labels.precontact_mask(fz, ep, contact_threshold=thr), ref_precontact_mask(fz, ep, thr)
        )


def test_extract_fstar_given_contact_mask_matches_reference():
    rng = np.random.default_rng(11)
    for _ in range(150):
        fz, g, ep = _random_dataset(rng, int(rng.integers(1, 6)))
        contact = rng.random(len(fz)) < 0.8
        kw = dict(stable_frames=int(rng.integers(0, 4)), min_frames=int(rng.integers(1, 4)))
        _assert_labels_equal(
            labels.extract_fstar(fz, g, ep, contact=contact, **kw), ref_extract_fstar(fz, g, ep, contact=contact, **kw)
        )
        np.testing.assert_array_equal(
            labels.precontact_mask(fz, ep, contact=contact), ref_precontact_mask(fz, ep, contact=contact)
        )


def test_extract_fstar_float32_arithmetic_reading():
    # reading: the gripper test |g[u] - g[t]| <= stable_tol is evaluated in float32
    # (what numpy does for float32 arrays and a Python-float tolerance under NEP 50).
    rng = np.random.default_rng(5)
    steps = np.array([0, 0.001, 0.0009999, 0.0010001, 0.00099999994, -0.001])
    for _ in range(400):
        n = int(rng.integers(3, 25))
        g = float(rng.uniform(0, 0.1)) + np.cumsum(rng.choice(steps, n) * (rng.random(n) < 0.5))
        fz = np.where(np.arange(n) >= rng.integers(0, n), rng.uniform(-5, -0.1, n), 0.0)
        fz[rng.integers(0, n)] = -0.2
        ep = np.zeros(n, np.int64)
        kw = dict(stable_frames=int(rng.integers(1, 4)), min_frames=int(rng.integers(1, 3)))
        _assert_labels_equal(labels.extract_fstar(fz, g, ep, **kw), ref_extract_fstar(fz, g, ep, f32_arith=True, **kw))


def test_extract_fstar_hand_cases():
    z = np.zeros
    # contact at frame 0, window exactly min_frames, even count -> mean of the middle two
    fz = np.array([-1.0, -2.0, -4.0, -3.0, 0.0, -9.0])
    got = labels.extract_fstar(fz, z(6), z(6, np.int64), stable_frames=1, min_frames=4)
    assert (got.onset[0], got.closure_end[0], got.settle_start[0], got.settle_end[0]) == (0, 0, 0, 4)
    assert got.fstar[0] == np.float32(-2.5) and got.reason == [""]
    got = labels.extract_fstar(fz, z(6), z(6, np.int64), stable_frames=1, min_frames=5)
    assert got.reason == ["window_too_short"] and math.isnan(got.fstar[0]) and got.settle_end[0] == 4
    # closure_end needs t + stable_frames inside the episode: 5 frames, stable_frames 4 ok, 5 not
    fz = np.full(5, -1.0)
    assert labels.extract_fstar(fz, z(5), z(5, np.int64), stable_frames=4, min_frames=1).closure_end[0] == 0
    got = labels.extract_fstar(fz, z(5), z(5, np.int64), stable_frames=5, min_frames=1)
    assert got.reason == ["never_settled"] and got.closure_end[0] == -1 and got.onset[0] == 0
    # single-frame episodes, ids unsorted: results in ascending id order
    got = labels.extract_fstar([-1.0, 0.0], [0.0, 0.0], [7, 3], stable_frames=0, min_frames=1)
    assert list(got.episode) == [3, 7] and got.reason == ["no_contact", ""]
    assert list(got.onset) == [-1, 0] and got.fstar[1] == np.float32(-1.0)
    np.testing.assert_array_equal(labels.precontact_mask([-1.0, 0.0], [7, 3]), [False, True])
    # unsuccessful: ineligible whatever the force trace; every index undefined (-1)
    got = labels.extract_fstar(np.full(8, -1.0), z(8), z(8, np.int64), success={0: False})
    assert got.reason == ["unsuccessful"] and list(got.onset) == [-1] and not got.eligible[0]
    # success must be constant within an episode
    with pytest.raises(ValueError):
        labels.extract_fstar(np.full(4, -1.0), z(4), [0, 0, 1, 1], success=[True, False, True, True])


# --------------------------------------------------------------------------------------
# Section 4 reference
# --------------------------------------------------------------------------------------


def ref_wrench_mae(pred, target, episode_index, mask=None):
    err = np.abs(np.asarray(pred, np.float32).astype(np.float64) - np.asarray(target, np.float32).astype(np.float64))
    keep = np.ones(len(err), bool) if mask is None else np.asarray(mask, bool)
    per, dropped = [], 0
    for ii in _groups(episode_index)[1]:
        ii = ii[keep[ii]]
        if len(ii) == 0:
            dropped += 1
        else:
            per.append(err[ii].mean(axis=0))
    return dict(zip(WRENCH, np.mean(per, axis=0) if per else np.full(6, np.nan))), dropped


def ref_deformation_mae(pred, target, episode_index, scale=None):
    d = np.abs(np.asarray(pred, np.float32).astype(np.float64) - np.asarray(target, np.float32).astype(np.float64))
    if scale is not None:
        d = d / np.asarray(scale, np.float32).astype(np.float64)
    per_frame = d.reshape(len(d), -1).mean(axis=1)
    return float(np.mean([per_frame[ii].mean() for ii in _groups(episode_index)[1]]))


def ref_fstar_errors(pred, reference, episode_index, eligible):
    p = np.asarray(pred, np.float32)
    r = np.asarray(reference, np.float32).astype(np.float64)
    e = np.asarray(eligible, bool)
    errs = []
    for ii in _groups(episode_index)[1]:
        finite = r[ii][np.isfinite(r[ii])]
        jj = ii[e[ii]]
        if len(finite) and len(jj):
            errs.append(float(np.median(p[jj])) - finite[0])
    if not errs:
        return {"mae": math.nan, "signed": math.nan, "episodes": 0}
    return {"mae": float(np.mean(np.abs(errs))), "signed": float(np.mean(errs)), "episodes": len(errs)}


def _close(a, b):
    return math.isnan(a) if math.isnan(b) else abs(a - b) <= 1e-6 * max(1.0, abs(b))


def test_metrics_match_reference():
    rng = np.random.default_rng(1)
    for _ in range(300):
        n, n_ids = int(rng.integers(1, 40)), int(rng.integers(1, 6))
        ep = rng.choice(rng.choice(np.arange(-3, 50), n_ids, replace=False), n)
        dt = np.float32 if rng.random() < 0.5 else np.float64
        p, t = (rng.normal(size=(n, 6)) * 3).astype(dt), rng.normal(size=(n, 6)).astype(dt)
        if rng.random() < 0.3:
            p = np.asfortranarray(p)
        mask = None if rng.random() < 0.3 else rng.random(n) < 0.5
        got = metrics.wrench_mae(p, t, ep, mask=mask)
        exp, dropped = ref_wrench_mae(p, t, ep, mask)
        assert set(got) == set(WRENCH)
        assert all(_close(got[k], exp[k]) for k in WRENCH), (got, exp)
        assert metrics.wrench_per_episode(p, t, ep, mask=mask).n_dropped == dropped

        gh, gw = int(rng.integers(1, 4)), int(rng.integers(1, 4))
        dp = rng.normal(size=(n, gw, gh, 3)).astype(dt).transpose(0, 2, 1, 3)  # non-C-contiguous
        dtg = rng.normal(size=(n, gh, gw, 3)).astype(dt)
        scale = None if rng.random() < 0.4 else rng.uniform(0.1, 3, 3)
        assert _close(metrics.deformation_mae(dp, dtg, ep, scale=scale), ref_deformation_mae(dp, dtg, ep, scale))

        pf = (rng.integers(-20, 20, n) * 0.25).astype(dt)  # ties, even counts
        table = {int(i): (math.nan if rng.random() < 0.3 else float(rng.integers(-40, 0)) * 0.5) for i in np.unique(ep)}
        ref = np.array([table[int(i)] for i in ep], dtype=dt)
        eligible = rng.random(n) < 0.6
        got_f = metrics.fstar_errors(pf, ref, ep, eligible=eligible)
        exp_f = ref_fstar_errors(pf, ref, ep, eligible)
        assert got_f["episodes"] == exp_f["episodes"]
        assert _close(got_f["mae"], exp_f["mae"]) and _close(got_f["signed"], exp_f["signed"]), (got_f, exp_f)
        # default eligible frames = the pre-contact frames (given fz)
        fz = rng.choice([0.0, -0.1, -0.5, -1.0], n)
        got_f = metrics.fstar_errors(pf, ref, ep, fz=fz)
        exp_f = ref_fstar_errors(pf, ref, ep, ref_precontact_mask(fz, ep))
        assert got_f["episodes"] == exp_f["episodes"] and _close(got_f["mae"], exp_f["mae"])

        b, v = float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5))
        assert _close(metrics.reduction_percent(b, v), 100.0 * (b - v) / b)


def test_metrics_hand_cases():
    # each episode counts once: episode 0 has 3 frames of error 1, episode 1 one frame of error 3
    p = np.zeros((4, 6))
    t = np.array([[1.0] * 6, [1.0] * 6, [1.0] * 6, [3.0] * 6])
    assert metrics.wrench_mae(p, t, [0, 0, 0, 1])["Fz"] == pytest.approx(2.0)
    # a mask that removes episode 1 entirely drops it
    assert metrics.wrench_mae(p, t, [0, 0, 0, 1], mask=[True, True, True, False])["Mz"] == pytest.approx(1.0)
    # F*: median over eligible frames; signed error negative when the model asks for more
    got = metrics.fstar_errors([-3.0, -1.0, -2.0, -4.0, 5.0], [-1.0] * 5, [0] * 5, eligible=[1, 1, 1, 1, 0])
    assert got == {"mae": pytest.approx(1.5), "signed": pytest.approx(-1.5), "episodes": 1}
    assert metrics.reduction_percent(4.0, 1.0) == pytest.approx(75.0)


# --------------------------------------------------------------------------------------
# Section 5 reference
# --------------------------------------------------------------------------------------


class RefController:
    """SPEC 5. Readings of what SPEC leaves open: while a stop awaits confirmation
    the gripper keeps closing (the rule has not said stop yet); `fault` "closed_without_target" when the
    measured position is at/past closed and the rule says continue; a timeout
    counts closing ticks (non-finite ones too) since start_closing or the last
    slip; a non-finite tick breaks a confirmation run."""

    def __init__(self, *, step, closed_position, open_position=0.0, fstar_window=5,
                 fstar_bounds=(-40.0, -0.05), confirm_frames=1, slip_margin=None, timeout_steps=None):
        self.inc, self.closed, self.open = step, closed_position, open_position
        self.window, self.bounds, self.confirm = fstar_window, fstar_bounds, confirm_frames
        self.slip, self.timeout = slip_margin, timeout_steps
        self.dir = math.copysign(1.0, closed_position - open_position)
        self.reset()

    def reset(self):
        self.state, self.target, self.reason = "approach", None, ""
        self.preds, self.count, self.hold, self.ticks, self.last = [], 0, None, 0, math.nan

    def start_closing(self):
        if self.state != "approach":
            return
        if not self.preds:
            self.state, self.reason = "fault", "no_target"
            return
        m = float(np.median(self.preds[-self.window :]))
        self.target = min(max(m, self.bounds[0]), self.bounds[1])
        self.state, self.reason = "closing", "start_closing"

    def _enter(self, state, reason, g):
        self.state, self.reason, self.hold, self.last = state, reason, g, g
        return g

    def step(self, fz, fs, g):
        if self.state == "approach":  # collect, do not move
            if math.isfinite(fs):
                self.preds.append(fs)
            if math.isfinite(g):
                self.last = g
            return self.last
        if self.state == "holding" and self.slip is not None and math.isfinite(fz) and math.isfinite(g) \
                and fz > self.target + self.slip:
            self.state, self.reason, self.count, self.ticks = "closing", "slip", 0, 0
        if self.state != "closing":
            return self.hold
        self.ticks += 1
        timed_out = self.timeout is not None and self.ticks >= self.timeout
        if not (math.isfinite(fz) and math.isfinite(g)):
            self.count = 0
            if math.isfinite(g):
                self.last = g
            return self._enter("fault", "timeout", self.last) if timed_out else self.last
        if fz <= self.target:
            self.count += 1
            if self.count >= self.confirm:
                return self._enter("holding", "target_reached", g)
        else:
            self.count = 0
            if (g - self.closed) * self.dir >= 0:
                return self._enter("fault", "closed_without_target", g)
        command = g + self.dir * self.inc
        command = min(command, self.closed) if self.dir > 0 else max(command, self.closed)
        if timed_out:
            return self._enter("fault", "timeout", g)
        self.last = command
        return command


def _same(a, b):
    return a == b or (math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("seed", range(3))
def test_controller_matches_reference(seed):
    rng = np.random.default_rng(100 + seed)
    for _ in range(400):
        d = 1 if rng.random() < 0.5 else -1
        open_p = float(rng.integers(-3, 3)) * 0.25
        kw = dict(step=float(rng.choice([0.25, 0.5, 0.125, 0.3])), closed_position=open_p + d * float(rng.integers(1, 12)) * 0.25,
                  open_position=open_p, fstar_window=int(rng.integers(1, 7)), confirm_frames=int(rng.integers(1, 4)))
        if rng.random() < 0.5:
            kw["fstar_bounds"] = (-float(rng.integers(2, 20)), -float(rng.integers(0, 2)) * 0.5)
        if rng.random() < 0.4:
            kw["slip_margin"] = float(rng.choice([0.0, 0.5, 1.0]))
        if rng.random() < 0.4:
            kw["timeout_steps"] = int(rng.integers(1, 10))
        got, exp = zerotouch.TerminationController(**kw), RefController(**kw)
        g = open_p
        for _ in range(int(rng.integers(0, 9))):  # approach
            fs = float(rng.choice([np.nan, -1, -2, -3, -50, 0.0, -2.5, math.inf]))
            gm = g if rng.random() < 0.85 else math.nan
            fz = float(rng.normal())
            assert _same(got.step(fz, fs, gm), exp.step(fz, fs, gm))
            assert got.state == "approach"
        got.start_closing()
        exp.start_closing()
        assert (got.state, got.target, got.reason) == (exp.state, exp.target, exp.reason)
        for _ in range(25):
            if exp.state == "fault":
                break
            tgt = exp.target
            fz = float(tgt + rng.choice([-1, -0.5, 0, 0.5, 1, 2])) if rng.random() < 0.9 else math.nan
            gm = g if rng.random() < 0.9 else math.nan
            fs = float(rng.normal()) if rng.random() < 0.8 else math.nan
            a, b = got.step(fz, fs, gm), exp.step(fz, fs, gm)
            assert _same(a, b) and (got.state, got.reason) == (exp.state, exp.reason), (kw, fz, gm, a, b)
            if math.isfinite(a):
                g = a  # the gripper tracks the command
        got.reset()
        assert (got.state, got.target) == ("approach", None)


def test_controller_hand_cases():
    # decreasing direction; window of 3 of 4 predictions, NaN skipped, clamped to bounds
    c = zerotouch.TerminationController(step=0.5, closed_position=-2.0, open_position=1.0, fstar_window=3)
    for fs in (-9.0, -1.0, math.nan, -2.0, -4.0):
        assert c.step(0.0, fs, 1.0) == 1.0
    c.start_closing()
    assert c.state == "closing" and c.target == -2.0
    assert c.step(-1.0, 0.0, 1.0) == 0.5
    assert c.step(math.nan, 0.0, 0.5) == 0.5  # non-finite: no motion
    assert c.step(-2.0, 0.0, 0.25) == 0.25 and c.state == "holding"  # F̂z <= F̂*: stop at the measured position
    assert c.step(-0.1, 0.0, 0.3) == 0.25  # held from then on
    # clamp of the target to fstar_bounds, even-count median
    c = zerotouch.TerminationController(step=0.1, closed_position=1.0, fstar_window=4, fstar_bounds=(-3.0, -0.5))
    for fs in (-1.0, -100.0, -100.0, 0.0):
        c.step(0.0, fs, 0.0)
    c.start_closing()
    assert c.target == -3.0
    c = zerotouch.TerminationController(step=0.1, closed_position=1.0, fstar_window=4)
    for fs in (-1.0, -2.0, -4.0, -3.0):
        c.step(0.0, fs, 0.0)
    c.start_closing()
    assert c.target == -2.5
    # no finite prediction -> fault
    c = zerotouch.TerminationController(step=0.1, closed_position=1.0)
    c.step(0.0, math.inf, 0.0)
    c.start_closing()
    assert c.state == "fault"
