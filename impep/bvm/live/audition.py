"""The binaural cues of a step: pooled into one observation, and the salience they give the gaze.
"""


import math
from dataclasses import replace

import numpy as np


def pool_cues(active: list):
    """One observation from a step's active cue vectors (one per 50 ms buffer): they are far
    from independent, so they are pooled into their mean (ITD and each ILD) — one
    evaluation of the auditory model per step instead of one per buffer."""
    if len(active) == 1:
        return active[0]
    return replace(active[-1], tau=float(np.mean([a.tau for a in active])),
                   ild=np.mean([a.ild for a in active], axis=0))

#: the most one step of audition may raise a cell's log-odds (nats). With the default ceiling
#: (0.45) a cell's own odds would stop at 0.5, but the prediction mixes in its neighbours
#: (local motion), which lifts a voiced region further; with (ceiling, step) = (0.45, 0.2)
#: audio-only cells stay below the 0.75 report threshold on the single_speaker scene
AUDIO_STEP_LOGODDS = 0.2


def auditory_salience(log_odds: np.ndarray, grid, phi_range: tuple[float, float] | None = None,
                      horizon_sigma: float = math.radians(20.0)) -> np.ndarray | None:
    """Per line of sight, how strongly the cues just heard point there: the best log-odds
    along the ray, above its median over the map, scaled to [0, 1]; None when flat.

    Binaural cues cannot tell front from back (the table is built symmetric, Pinho et al.
    2008): the map keeps both images, but for the gaze the back image is folded onto the front one
    (θ ↔ π − θ), which the cameras can then check. Beyond a metre binaural cues fix the
    azimuth well and the elevation poorly (Pinho et al. 2008: cones of confusion), so the salience
    of an azimuth is its best support over the calibrated elevations, spread over elevation with a
    horizon prior (Gaussian, σ = ``horizon_sigma``): the gaze takes the voice's azimuth and
    lets vision find its height.
    """
    best = log_odds.max(axis=0)
    best = best - np.median(best)
    th = grid.theta_centres()
    back = np.abs(th) > np.pi / 2
    if back.any() and grid.wraps_theta:
        mirror = grid.theta_index(np.where(th >= 0, np.pi - th, -np.pi - th))
        front = ~back & (mirror >= 0)
        best[front] = np.maximum(best[front], best[mirror[front]])
        best[back] = 0.0
    ph = grid.phi_centres()
    if phi_range is not None:
        best[:, (ph < phi_range[0]) | (ph > phi_range[1])] = -np.inf
    per_azimuth = best.max(axis=1)
    top = float(per_azimuth.max())
    if not top > 1.0:        # less than e:1 over the typical direction: nothing stands out
        return None
    s = np.clip(per_azimuth / top, 0.0, 1.0)
    return s[:, None] * np.exp(-0.5 * (ph[None, :] / horizon_sigma) ** 2)
