"""What a classifier was trained on, and whether an input is like it.

A linear classifier's probabilities are softmax scores: far from every
class they still sum to one and one of them is near 1, so ``p = 1.00``
says nothing about an input unlike the training data.  A
:class:`TrainingProfile` keeps, beside the model, the training set's
per-class means and pooled within-class covariance in the model's input
features and the frame sizes of its videos; :func:`check_input` says
when an input lies farther from every class than a new sample of that
class would (Mahalanobis distance against a prediction bound), was filmed
at another frame size, or is of an object type the model never saw, and
then that the probabilities are not to be trusted.

The bound is the one for a new sample of a Gaussian class whose mean and
covariance were both estimated from the training set (Hotelling's T²):
with ``n_k`` samples of the class, ``nu = n - c`` degrees of freedom of the
pooled covariance and ``d`` features, ``T² = (1 + 1/n_k) nu d / (nu - d + 1)
F(d, nu - d + 1)``, at the quantile :data:`FEATURE_DISTANCE_QUANTILE`.  A
chi-square bound would ignore that the spread itself is estimated: on
held-out simulated trials of the paper's design (59 videos, 10 features) it
flagged trials of a known class as unlike the training data.

Units: features as the model takes them (:mod:`palpate.perception.features`);
distances in within-class standard deviations; frame sizes ``(cols, rows)`` px.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import f as f_distribution

__all__ = ["FEATURE_DISTANCE_QUANTILE", "TrainingProfile", "InputCheck", "check_input", "video_frame_size",
           "clip_frame_size"]

#: suffixes of the video files a trial folder may hold
VIDEO_SUFFIXES = (".mkv", ".avi", ".mp4", ".mov", ".y4m", ".webm")

#: a new sample of a Gaussian class lies within its class's distance bound with this probability (1 in 1000
#: inputs like the training data is flagged); the bound is never below the farthest training sample's distance
FEATURE_DISTANCE_QUANTILE = 0.999
#: ridge added to the within-class covariance, as a fraction of each feature's total variance: a feature that
#: does not vary within the classes (one sample per class, a constant) must not make the distance infinite
COVARIANCE_RIDGE = 1e-3


@dataclass(frozen=True)
class TrainingProfile:
    """The spread of a training set in the model's features, and the frame sizes it was filmed at.

    Attributes
    ----------
    feature_names : tuple of str, length d
    classes : tuple of str, length c
        In the model's order.
    class_means : ndarray, shape (c, d)
        Mean feature vector of each class.
    class_counts : ndarray of int, shape (c,)
        Training samples per class.
    within_covariance : ndarray, shape (d, d)
        Pooled within-class covariance, with the ridge :data:`COVARIANCE_RIDGE` added.
    largest_training_distance : float
        Largest distance of a training sample to its own class mean (within-class SDs).
    frame_sizes_px : tuple of (int, int)
        Distinct frame sizes ``(cols, rows)`` of the training videos; empty when unknown.
    """

    feature_names: tuple[str, ...]
    classes: tuple[str, ...]
    class_means: np.ndarray
    class_counts: np.ndarray
    within_covariance: np.ndarray
    largest_training_distance: float
    frame_sizes_px: tuple[tuple[int, int], ...] = ()

    @classmethod
    def fit(cls, features: np.ndarray, labels: Sequence[str], *, feature_names: Sequence[str],
            classes: Sequence[str], frame_sizes_px: Sequence[tuple[int, int]] = ()) -> TrainingProfile:
        """The profile of a training set.

        Parameters
        ----------
        features : ndarray, shape (n, d)
            The training features, as the model was fitted on them.
        labels : sequence of str, length n
        feature_names : sequence of str, length d
        classes : sequence of str
            The model's classes (every label must be one).
        frame_sizes_px : sequence of (int, int)
            Frame sizes ``(cols, rows)`` of the training videos (repeats are merged).
        """
        x = np.asarray(features, dtype=np.float64)
        y = np.asarray([str(v) for v in labels])
        n, d = x.shape
        means = np.stack([x[y == c].mean(axis=0) for c in classes])
        counts = np.array([int(np.sum(y == c)) for c in classes])
        centred = x - means[[list(classes).index(v) for v in y]]
        dof = max(n - len(classes), 1)
        within = centred.T @ centred / dof
        total = np.var(x, axis=0)
        ridge = COVARIANCE_RIDGE * np.where(total > 0, total, 1.0)
        within = within + np.diag(ridge)
        profile = cls(feature_names=tuple(feature_names), classes=tuple(classes), class_means=means,
                      class_counts=counts, within_covariance=within, largest_training_distance=0.0,
                      frame_sizes_px=tuple(sorted({(int(c), int(r)) for c, r in frame_sizes_px})))
        own = [profile._distances(row)[list(classes).index(v)] for row, v in zip(x, y)]
        return dataclasses.replace(profile, largest_training_distance=float(max(own)) if own else 0.0)

    @property
    def distance_thresholds(self) -> np.ndarray | None:
        """Per class, the distance beyond which an input is unlike that class, within-class SDs; shape (c,).

        The Hotelling prediction bound of the module docstring, or the
        farthest training sample's distance when that is larger; None when
        the training set is too small for the bound (``n - c < d``).
        """
        d = len(self.feature_names)
        nu = int(np.sum(self.class_counts)) - len(self.classes)
        if nu - d + 1 < 1:
            return None
        quantile = float(f_distribution.ppf(FEATURE_DISTANCE_QUANTILE, d, nu - d + 1))
        t2 = (1.0 + 1.0 / self.class_counts) * nu * d / (nu - d + 1) * quantile
        return np.maximum(np.sqrt(t2), self.largest_training_distance)

    def _distances(self, x: np.ndarray) -> np.ndarray:
        diff = self.class_means - np.asarray(x, dtype=np.float64)[None, :]
        solved = np.linalg.solve(self.within_covariance, diff.T)
        return np.sqrt(np.maximum(np.einsum("ij,ji->i", diff, solved), 0.0))

    def nearest(self, x: np.ndarray) -> tuple[float, str, float | None]:
        """The class one feature vector ``(d,)`` is most like: distance, class and that class's threshold.

        Most like: the smallest distance relative to the class's threshold
        (the smallest distance when the thresholds are unavailable).
        """
        dist = self._distances(x)
        thresholds = self.distance_thresholds
        k = int(np.argmin(dist if thresholds is None else dist / thresholds))
        return float(dist[k]), self.classes[k], None if thresholds is None else float(thresholds[k])

    def farthest_feature(self, x: np.ndarray, cls: str) -> tuple[str, float]:
        """The feature farthest from class ``cls``'s mean, and how far in within-class SDs (signed)."""
        mean = self.class_means[self.classes.index(cls)]
        z = (np.asarray(x, dtype=np.float64) - mean) / np.sqrt(np.diag(self.within_covariance))
        j = int(np.argmax(np.abs(z)))
        return self.feature_names[j], float(z[j])


@dataclass
class InputCheck:
    """How an input compares with a model's training data.

    Attributes
    ----------
    warnings : list of str
        Each way the input is unlike the training data (then the
        probabilities are not to be trusted).
    notes : list of str
        Checks that could not be made, and why.
    distance : float or None
        Mahalanobis distance to the training class the input is most like (within-class SDs).
    threshold : float or None
        That class's distance threshold (None: unavailable).
    """

    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    distance: float | None = None
    threshold: float | None = None

    @property
    def reliable(self) -> bool:
        """No warning: the input is like the training data as far as was checked."""
        return not self.warnings


def check_input(
    profile: TrainingProfile | None,
    classes: Sequence[str],
    features: np.ndarray | None,
    *,
    frame_size_px: tuple[int, int] | None = None,
    object_label: str | None = None,
) -> InputCheck:
    """Compare one input with what a model was trained on.

    Parameters
    ----------
    profile : TrainingProfile or None
        None: a model file written before profiles were stored (the feature
        and frame-size checks are then unavailable, said in ``notes``).
    classes : sequence of str
        The model's classes.
    features : ndarray, shape (d,), optional
        The input's features in the model's order.
    frame_size_px : (int, int), optional
        The input's frame size ``(cols, rows)``.
    object_label : str, optional
        The input's object type, when its labels say it.

    Returns
    -------
    InputCheck
    """
    check = InputCheck()
    if object_label is not None and object_label not in classes:
        check.warnings.append(f"the input is labelled {object_label}, an object type the model never saw "
                              f"(it knows {', '.join(classes)}): it can only answer one of those")
    if profile is None:
        check.notes.append("the model file holds no training statistics (written before they were stored): "
                           "the feature-distance and frame-size checks are unavailable; retrain with "
                           "`palpate train` to have them")
        return check
    if features is not None:
        distance, nearest, threshold = profile.nearest(features)
        check.distance, check.threshold = distance, threshold
        if threshold is None:
            check.notes.append(f"too few training samples ({int(np.sum(profile.class_counts))} for "
                               f"{len(profile.feature_names)} features and {len(profile.classes)} classes) to bound "
                               "a class's spread: the feature-distance check is unavailable")
        elif distance > threshold:
            name, z = profile.farthest_feature(features, nearest)
            check.warnings.append(
                f"its features lie {distance:.1f} within-class SDs from the closest training class ({nearest}), "
                f"beyond the {threshold:.1f} a new {nearest} sample stays within "
                f"{100 * FEATURE_DISTANCE_QUANTILE:g} % of the time (Mahalanobis distance; "
                f"{name} is {z:+.1f} SDs off {nearest}'s mean)")
    if not profile.frame_sizes_px:
        check.notes.append("the training frame size is unknown: the frame-size check is unavailable")
    elif frame_size_px is not None and tuple(frame_size_px) not in profile.frame_sizes_px:
        trained = ", ".join(f"{c}x{r}" for c, r in profile.frame_sizes_px)
        check.warnings.append(f"it was filmed at {frame_size_px[0]}x{frame_size_px[1]} px, the training videos "
                              f"at {trained} px (flow statistics depend on the resolution)")
    return check


def video_frame_size(path: str | Path) -> tuple[int, int] | None:
    """The frame size ``(cols, rows)`` px a video file's container states (None: not a readable video)."""
    import cv2

    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            return None
        cols, rows = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        capture.release()
    return (cols, rows) if cols > 0 and rows > 0 else None


def clip_frame_size(path: str | Path) -> tuple[int, int] | None:
    """The frame size ``(cols, rows)`` px of a video file, or of the first readable video in a folder (a trial).

    None when there is no readable video (a probe run's folder holds its
    windows under other names: read those with the recording reader).
    """
    path = Path(path)
    if path.is_file():
        return video_frame_size(path)
    if not path.is_dir():
        return None
    for video in sorted(p for p in path.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES):
        size = video_frame_size(video)
        if size is not None:
            return size
    return None
