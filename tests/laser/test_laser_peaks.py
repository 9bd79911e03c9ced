"""Peak extraction against exact synthetic stripes: sub-pixel accuracy, ambient light, rejections, batching."""

import numpy as np
import pytest
from laser_stripes import stripe_frame

from stripeline.edge.laser import PeakExtractor, PeakParams, extract_peaks


@pytest.mark.parametrize("sigma", [1.0, 1.4, 2.0])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_subpixel_error_on_clean_stripes(sigma, dtype):
    errors = []
    for seed in range(3):
        frame, truth = stripe_frame(480, 752, seed=seed, sigma=sigma, dtype=dtype)
        position, quality = extract_peaks(frame)
        assert np.isfinite(position).all() and (quality > 0.5).all()
        errors.append(position - truth)
    errors = np.concatenate(errors)
    assert np.abs(errors).max() <= 0.05, f"max error {np.abs(errors).max():.3f} px"


def test_ambient_ramp_and_noise_keep_the_centre():
    frame, truth = stripe_frame(480, 752, seed=4, background=30.0, ramp=60.0, noise=1.5)
    position, _ = extract_peaks(frame)
    error = position - truth
    assert np.isfinite(error).all()
    assert np.sqrt(np.mean(error ** 2)) < 0.05 and np.abs(error).max() < 0.25


def test_rows_orientation_is_the_transpose():
    frame, truth = stripe_frame(200, 300, seed=1)
    position, _ = extract_peaks(np.ascontiguousarray(frame.T), along="rows")
    assert np.abs(position - truth).max() <= 0.05


def test_dark_wide_and_double_stripes_are_rejected():
    frame, _ = stripe_frame(240, 300, seed=2, amplitude=150.0)
    frame[:, 0:20] = 10  # no laser at all
    wide, _ = stripe_frame(240, 300, seed=2, sigma=5.0, amplitude=150.0)
    frame[:, 100:120] = wide[:, 100:120]  # smeared (a reflection off a shiny edge)
    frame[30:34, 200:220] = 160  # a second bright stripe far from the first
    position, quality = extract_peaks(frame)
    for cols in (slice(0, 20), slice(100, 120), slice(200, 220)):
        assert np.isnan(position[cols]).all() and (quality[cols] == 0).all()
    assert np.isfinite(position[20:100]).all()


def test_double_stripe_rule_picks_the_requested_side():
    frame, truth = stripe_frame(240, 300, seed=3, amplitude=150.0)
    other, other_truth = stripe_frame(240, 300, seed=3, amplitude=150.0)
    # the same stripe again 60 rows lower: two clean stripes in every column
    both = np.maximum(frame, np.roll(other, 60, axis=0))
    lower = extract_peaks(both, PeakParams(double="lower_row"))[0]
    higher = extract_peaks(both, PeakParams(double="higher_row"))[0]
    inner = slice(10, 290)
    assert np.abs(lower[inner] - truth[inner]).max() <= 0.05
    assert np.abs(higher[inner] - (truth[inner] + 60)).max() <= 0.05
    assert np.isnan(extract_peaks(both)[0][inner]).all()  # default: reject


def test_batch_equals_single_frames():
    frames = np.stack([stripe_frame(120, 160, seed=s, noise=2.0)[0] for s in range(5)])
    extractor = PeakExtractor(frames.shape[1:])
    batch_pos, batch_q = extractor.batch(frames)
    for i, frame in enumerate(frames):
        pos, q = extractor(frame)
        np.testing.assert_array_equal(pos, batch_pos[i])
        np.testing.assert_array_equal(q, batch_q[i])


def test_bad_frames_are_refused_clearly():
    extractor = PeakExtractor((120, 160))
    with pytest.raises(ValueError, match="120, 160"):
        extractor(np.zeros((100, 160), np.uint8))
    with pytest.raises(ValueError, match="8- or 16-bit"):
        PeakExtractor((120, 160), np.float32)


def test_c_kernel_and_numpy_agree(monkeypatch):
    """The C twin follows the same rules: identical centres and qualities (within float rounding)."""
    from stripeline.edge.laser import native

    lib, why = native.load()
    assert lib is not None, f"the C kernel must build here (gcc is installed): {why}"
    for height in (240, 243):  # 243: a short last block of rows
        frames = []
        for seed in range(3):
            frame, _ = stripe_frame(height, 320, seed=seed, noise=2.0, ramp=30.0)
            frame[20:24, 100:130] = 200  # double stripes
            frame[-3:, 200:210] = 255  # light at the very bottom edge
            frames.append(frame)
        _agree(np.stack(frames))


def _agree(frames):
    for dtype in (np.uint8, np.uint16):
        stack = frames.astype(dtype) * (257 if dtype == np.uint16 else 1)
        for double in ("reject", "lower_row", "higher_row"):
            params = PeakParams(double=double)
            c_pos, c_q = PeakExtractor(stack.shape[1:], dtype, params, backend="native").batch(stack)
            n_pos, n_q = PeakExtractor(stack.shape[1:], dtype, params, backend="numpy").batch(stack)
            np.testing.assert_array_equal(np.isnan(c_pos), np.isnan(n_pos))
            np.testing.assert_allclose(c_pos, n_pos, atol=2e-4, equal_nan=True)
            np.testing.assert_allclose(c_q, n_q, atol=2e-4)


def test_numpy_fallback_says_so(monkeypatch, capsys):
    from stripeline.edge.laser import native, peaks

    monkeypatch.setattr(native, "_LOADED", {})
    monkeypatch.setattr(peaks, "_NOTED", [])
    monkeypatch.setenv("STRIPELINE_PEAKS", "numpy")
    extractor = PeakExtractor((120, 160))
    assert extractor.backend == "numpy"
    assert "numpy" in capsys.readouterr().err
    frame, truth = stripe_frame(120, 160, seed=0)
    assert np.abs(extractor(frame)[0] - truth).max() <= 0.05
