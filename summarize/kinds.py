"""Objects and events: what kind of thing a cluster of photos shows (the pure core).

Quack, Leibe & Van Gool ("World-scale Mining of Objects and Events from Community Photo
Collections", CIVR 2008) tell an *object* (a building, a statue: photographed by many people
over months and years) from an *event* (a concert, a fair: most photos within a few days) by
the photos' distribution in time and by their tags. Per cluster (a place, or a landmark-scale
GPS cluster) the evidence here is

* ``window_share``: the share of its dated photos inside its densest ``window_days`` window
  (3 days: an event lasts one to three) -- the main test;
* ``n_days``: its distinct dates;
* ``n_photographers`` (and ``window_photographers``, inside that window): distinct people where
  EXIF tells them apart (Artist, else the camera's serial number, else make + model as the
  weakest proxy) -- one person's afternoon of shots of a garden is dense in time but no
  event;
* ``event_tags`` and ``event_tag_share``: the cluster's tags that speak of an event
  (``festival``, ``concert``, ``market``, ...) and the share of its photos carrying one.

A cluster is an event when at least ``min_dated`` of its photos are dated and at least
``event_share`` of them fall in the densest window (``tagged_share`` when ``tag_photo_share``
of its photos carry event tags), taken by at least ``min_photographers`` people when
photographers are known; a cluster with too few dated photos is an event only when
``undated_tag_share`` of its photos carry event tags. Everything else is an object. The
thresholds were chosen on synthetic collections (``bench/events.py``, seeds other than the ones
it reports on: the centre of the settings that label every training place right, event_share
0.55, tagged_share 0.35, min_photographers 4; 98.6 % right on the other seeds).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from index.config import comma_tuple, setting, show_comma

KINDS = ("object", "event")
# Words that speak of an event in photo tags (Flickr-style, lower case); a tag speaks of one
# when one of its words is one of these, optionally plural or followed by digits ("festival2015").
EVENT_WORDS = ("festival", "fest", "concert", "gig", "fair", "market", "parade", "carnival", "wedding",
               "conference", "marathon", "race", "match", "tournament", "exhibition", "expo", "ceremony",
               "celebration", "party", "protest", "rally", "show", "olympics", "games")


@dataclass(frozen=True)
class KindConfig:
    """Settings of the object / event decision (see the module notes).

    Parameters
    ----------
    window_days : float
        Length of the densest window (days; an event lasts one to three).
    event_share : float
        Share of a cluster's dated photos in its densest window that makes it an event.
    tagged_share : float
        The same share when event tags back it (``tag_photo_share`` of the photos carry one).
    tag_photo_share : float
        Share of a cluster's photos with an event tag for the tags to count.
    undated_tag_share : float
        With fewer than ``min_dated`` dated photos: share of photos with an event tag that
        makes the cluster an event.
    min_dated : int
        Dated photos needed to judge by time.
    min_photographers : int
        Distinct photographers inside the window an event needs, where photographers are known.
    event_words : tuple of str
        Words of event tags.
    """

    window_days: float = setting(3.0, "Days of the densest window of an event (Quack et al. 2008).",
                                 flags=("--event-window-days",), min=0, min_open=True)
    event_share: float = setting(0.55, "Share of a place's dated photos in its densest window that makes it an "
                                      "event.", flags=("--event-share",), min=0, max=1)
    tagged_share: float = setting(0.35, "That share when event tags back it.", flags=("--event-tagged-share",),
                                  min=0, max=1)
    tag_photo_share: float = setting(0.1, "Share of a place's photos with an event tag for the tags to count.",
                                     flags=("--event-tag-share",), min=0, max=1)
    undated_tag_share: float = setting(0.3, "Without enough dated photos: share with an event tag that makes an "
                                            "event.", flags=("--event-undated-tag-share",), min=0, max=1)
    min_dated: int = setting(4, "Dated photos needed to judge a place by time.", flags=("--event-min-dated",),
                             min=1)
    min_photographers: int = setting(4, "Distinct photographers an event needs in its window (where known).",
                                     flags=("--event-min-photographers",), min=1)
    event_words: tuple = setting(EVENT_WORDS, "Words of event tags (comma-separated).", flags=("--event-words",),
                                 parse=comma_tuple, show=show_comma, metavar="W1,W2,...")

    def validate(self) -> None:
        rules = (
            (not self.window_days > 0, "event window_days must be > 0"),
            (not 0 <= self.tagged_share <= self.event_share <= 1,
             "event shares must satisfy 0 <= tagged_share <= event_share <= 1"),
            (not 0 <= self.tag_photo_share <= 1 or not 0 <= self.undated_tag_share <= 1,
             "event tag shares must be in [0, 1]"),
            (self.min_dated < 1 or self.min_photographers < 1, "event min_dated and min_photographers must be >= 1"),
        )
        for broken, message in rules:
            if broken:
                raise ValueError(message)


@dataclass
class Kinds:
    """Kind and evidence of K clusters (:func:`cluster_kinds`), each field (K,)."""

    kind: np.ndarray                  # object: "object" | "event"
    n_photos: np.ndarray              # int64
    n_dated: np.ndarray               # int64
    window_share: np.ndarray          # float64, NaN without dated photos
    window_start_days: np.ndarray     # float64 days since 1970 (NaN)
    window_photos: np.ndarray         # int64
    n_days: np.ndarray                # int64
    n_photographers: np.ndarray       # int64
    window_photographers: np.ndarray  # int64
    event_tag_share: np.ndarray       # float64
    event_tags: list                  # K lists of str, most frequent first


def densest_window(labels: np.ndarray, t_days: np.ndarray, n: int, window_days: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The densest ``[start, start + window_days)`` window of each cluster's dated photos.

    Parameters
    ----------
    labels : (N,) int, cluster of each photo in ``[0, n)``, -1 for none.
    t_days : (N,) float, time in days (NaN undated).
    n : int, clusters.
    window_days : float

    Returns
    -------
    count : (n,) int64, dated photos in the densest window (0 without any).
    start : (n,) float64, its first photo's time (NaN without dated photos).
    in_window : (N,) bool, the photos inside it (ties: the earliest window).
    """
    labels = np.asarray(labels, np.int64)
    t = np.asarray(t_days, np.float64)
    ok = (labels >= 0) & np.isfinite(t)
    idx = np.flatnonzero(ok)
    order = idx[np.lexsort((t[idx], labels[idx]))]
    lab, tt = labels[order], t[order]
    count = np.zeros(n, np.int64)
    start = np.full(n, np.nan)
    in_window = np.zeros(len(labels), bool)
    if len(order) == 0:
        return count, start, in_window
    # one sorted key over (cluster, time): a window never reaches into the next cluster
    span = float(tt.max() - tt.min()) + 2 * window_days + 1.0
    key = lab * span + (tt - tt.min())
    ends = np.searchsorted(key, key + window_days, side="left")
    c = ends - np.arange(len(key))
    firsts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    best_c = np.maximum.reduceat(c, firsts)
    for f, bc in zip(firsts, best_c, strict=True):
        k = int(lab[f])
        j = f + int(np.flatnonzero(c[f:] == bc)[0])  # the earliest densest window
        count[k], start[k] = int(bc), float(tt[j])
        in_window[order[j:j + int(bc)]] = True
    return count, start, in_window


def _distinct(labels: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    ok = (labels >= 0) & (values >= 0)
    if not ok.any():
        return np.zeros(n, np.int64)
    pairs = np.unique(np.stack([labels[ok], values[ok]], 1), axis=0)
    return np.bincount(pairs[:, 0], minlength=n).astype(np.int64)


def event_tag_mask(vocab: np.ndarray, words: tuple[str, ...]) -> np.ndarray:
    """Which tags of ``vocab`` (T,) speak of an event: (T,) bool."""
    pat = re.compile(r"^(?:" + "|".join(re.escape(w.lower()) for w in words) + r")(?:s|es|\d+)?$") if words else None
    out = np.zeros(len(vocab), bool)
    if pat is None:
        return out
    for i, tag in enumerate(vocab):
        out[i] = any(pat.match(tok) for tok in re.split(r"[^0-9a-z]+", str(tag).lower()) if tok)
    return out


def cluster_kinds(labels: np.ndarray, t_days: np.ndarray, photographer: np.ndarray, tags: tuple,
                  n: int, cfg: KindConfig) -> Kinds:
    """Object or event, with the evidence, for each of ``n`` clusters of photos.

    Parameters
    ----------
    labels : (N,) int, cluster of each photo in ``[0, n)``, -1 for none.
    t_days : (N,) float, EXIF time in days since 1970 (NaN undated).
    photographer : (N,) int, photographer index, -1 unknown.
    tags : (tag_photo, tag_id, vocab)
        ``tag_photo``, ``tag_id`` (M,) int, (photo row, tag index) pairs of the photos' tags;
        ``vocab`` (T,) str, the tags.
    n : int, clusters.
    cfg : KindConfig

    Returns
    -------
    Kinds
    """
    labels = np.asarray(labels, np.int64)
    t = np.asarray(t_days, np.float64)
    who = np.asarray(photographer, np.int64)
    n_photos = np.bincount(labels[labels >= 0], minlength=n).astype(np.int64)
    dated = (labels >= 0) & np.isfinite(t)
    n_dated = np.bincount(labels[dated], minlength=n).astype(np.int64)
    count, start, in_win = densest_window(labels, t, n, cfg.window_days)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n_dated > 0, count / np.maximum(n_dated, 1), np.nan)
    day = np.where(dated, np.floor(np.nan_to_num(t)), -1).astype(np.int64)
    n_days = _distinct(labels, day, n)
    n_people = _distinct(labels, who, n)
    win_people = _distinct(np.where(in_win, labels, -1), who, n)
    # event tags: photos of each cluster carrying one, and which tags they are
    tag_photo, tag_id, vocab = tags
    is_ev = event_tag_mask(vocab, tuple(cfg.event_words))
    tag_photo, tag_id = np.asarray(tag_photo, np.int64), np.asarray(tag_id, np.int64)
    sel = is_ev[tag_id] & (labels[tag_photo] >= 0) if len(tag_id) else np.zeros(0, bool)
    ev_photo, ev_tag = tag_photo[sel], tag_id[sel]
    photos_tagged = np.bincount(labels[np.unique(ev_photo)], minlength=n) if len(ev_photo) else np.zeros(n)
    tag_share = photos_tagged / np.maximum(n_photos, 1)
    ev_tags: list[list[str]] = [[] for _ in range(n)]
    if len(ev_photo):
        pairs, cnt = np.unique(np.stack([labels[ev_photo], ev_tag], 1), axis=0, return_counts=True)
        for k, ti in pairs[np.lexsort((pairs[:, 1], -cnt, pairs[:, 0]))].tolist():  # most frequent first
            ev_tags[k].append(str(vocab[ti]))
    tagged = tag_share >= cfg.tag_photo_share
    thr = np.where(tagged, cfg.tagged_share, cfg.event_share)
    known_people = win_people > 0  # photographers unknown in the window: that test cannot be made
    by_time = (n_dated >= cfg.min_dated) & (np.nan_to_num(share) >= thr) \
        & (~known_people | (win_people >= cfg.min_photographers))
    by_tags = (n_dated < cfg.min_dated) & (tag_share >= cfg.undated_tag_share) & (n_photos > 0)
    kind = np.where(by_time | by_tags, "event", "object").astype(object)
    return Kinds(kind, n_photos, n_dated, share, start, count, n_days, n_people, win_people, tag_share, ev_tags)
