"""Pattern modelling (paper 002): the paper's grid-search method and the least-squares solver, on markers with known noise."""

import numpy as np
import pytest

from stripeline.edge.calib.board import Board
from stripeline.edge.calib.pattern_model import apply_homography, fit_homography, model_points, paper_pattern_model
from stripeline.sim.calib_render import pose, station_camera


def markers(angles=(10, 5, 0), sigma=1.2, seed=1):
    """A 9x6 board seen by an ideal pinhole at 500 mm: designed points, true and noisy image positions."""
    board = Board.parse("chessboard:9x6:25")
    camera = station_camera()
    camera.dist_coeffs[:] = 0
    rot, t = pose(*angles, (0, 0, 500), centre_on=board)
    design = board.object_points()
    true = camera.project(design @ rot.T + t)
    noisy = true + np.random.default_rng(seed).normal(0, sigma, true.shape)
    return design[:, :2], true, noisy


def mse(a, b):
    return np.mean((a - b) ** 2, axis=0)  # per coordinate (x, y), as the paper reports it


def test_least_squares_model_is_exact_without_noise():
    design, true, _ = markers(angles=(35, -20, 15))
    assert np.max(np.abs(model_points(design, true) - true)) < 1e-8


def test_least_squares_model_removes_most_of_the_noise():
    design, true, noisy = markers(sigma=1.2)
    modelled = model_points(design, noisy)
    before, after = mse(noisy, true), mse(modelled, true)
    assert np.all(before > 1.0)  # sigma^2 = 1.44
    # 8 parameters from 108 coordinates: what is left is about 8/108 of the noise power.
    assert np.all(after < 0.15 * before)


def test_paper_method_improves_with_the_centre_search_and_least_squares_is_at_least_as_good():
    design, true, noisy = markers(sigma=1.2)
    # A 60^3 plane grid instead of the paper's 100^3 keeps the test short; the bench runs the full one.
    paper = paper_pattern_model(design, noisy, plane_steps=60)
    assert paper.evaluations >= 60 ** 3
    assert np.sum(paper.mse) <= np.sum(paper.mse_initial)  # the centre search only keeps improvements
    assert np.all(mse(paper.points, true) < mse(noisy, true))  # the paper's method does denoise
    least_squares = model_points(design, noisy)
    # Same model family, no grid: the registration error is the same or lower (the criterion).
    assert np.sum(mse(least_squares, noisy)) <= np.sum(paper.mse) + 1e-9
    assert np.sum(mse(least_squares, true)) < np.sum(mse(paper.points, true))


def test_homography_needs_four_points():
    with pytest.raises(ValueError, match=">= 4"):
        fit_homography(np.zeros((3, 2)), np.zeros((3, 2)))
    h = fit_homography(np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]]), np.array([[0, 0], [2, 0], [2, 2], [0, 2.0]]))
    assert np.allclose(apply_homography(h, np.array([[0.5, 0.5]])), [[1.0, 1.0]])
