"""Names from tags: the most distinctive tags of each place or geo cluster.

Both papers name a cluster by the tags that are frequent in it and rare elsewhere: Simon et
al. 2007 compare a tag's frequency in a view cluster with its frequency in the whole set,
Crandall et al. 2009 divide a tag's count in a cluster by its count in the collection. We
score tag t in cluster c by its contribution to the KL divergence of the cluster's tag
distribution from the collection's,

    score(t, c) = p_c(t) * log(p_c(t) / p(t)),

with ``p_c(t)`` the share of the cluster's photos tagged t and ``p(t)`` the share of all
photos: a tag on every photo of a place and nowhere else scores ``log(N / n_c)``, a generic tag
("travel", "2006") about 0 wherever it is, a tag on one stray photo little (and it must occur
on ``min_photos`` photos of the cluster, be ``min_lift`` times more frequent there than in
the collection and be unlikely by chance -- Fisher's exact test, since small clusters of a small
collection otherwise name themselves after whichever generic tag fluctuated up -- to count at
all).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from index.config import setting


@dataclass(frozen=True)
class TagConfig:
    """Settings of tag ranking.

    Parameters
    ----------
    top_k : int
        Tags kept per cluster.
    min_photos : int
        Photos of the cluster that must carry a tag (fewer if the cluster is smaller).
    min_lift : float
        A tag must be at least this many times more frequent in the cluster than in the
        collection (Crandall et al.'s ratio): a generic tag a little above its average in one
        place is not a name. A cluster holding a share f of all photos cannot lift a tag
        above 1 / f; its bar is ``min(min_lift, (1 + 1 / f) / 2)``.
    max_p_value : float
        The tag's count in the cluster must be this unlikely if the cluster's photos were
        drawn at random from the collection (Fisher's exact test, one-sided: the
        hypergeometric tail ``P(X >= count)`` of ``n_c`` photos drawn from ``N`` of which
        ``df(t)`` carry the tag): in a small collection a generic tag on 3 of a place's 24
        photos (against 4 of 72 overall) is chance, ``P = 0.11``; a place's name on 17 of them
        is not.
    """

    top_k: int = setting(5, "Distinctive tags kept per place and geo cluster.", flags=("--top-tags",), min=0)
    min_photos: int = setting(2, "Photos of a cluster that must carry a tag.", flags=("--tag-min-photos",), min=1)
    min_lift: float = setting(2.0, "Times more frequent in the cluster than in the collection a tag must be.",
                              flags=("--tag-min-lift",), min=0)
    max_p_value: float = setting(0.01, "Fisher's exact test: how unlikely by chance a tag's count must be.",
                                 flags=("--tag-max-p",), min=0, max=1)


def distinctive_tags(labels: np.ndarray, tag_photo: np.ndarray, tag_id: np.ndarray,
                     vocabulary: np.ndarray, n_clusters: int | None = None,
                     cfg: TagConfig = TagConfig()) -> list[list[tuple[str, float]]]:
    """The most distinctive tags of every cluster.

    Parameters
    ----------
    labels : (N,) int
        Cluster of each photo of the collection, -1 for photos in no cluster (they still
        count in the collection's frequencies).
    tag_photo, tag_id : (T,) int
        One (photo index into ``labels``, tag index into ``vocabulary``) per tagging;
        duplicates count once.
    vocabulary : (V,) object
        Tag strings.
    n_clusters : int, optional
        Defaults to ``labels.max() + 1``.
    cfg : TagConfig

    Returns
    -------
    list of list of (tag, score)
        For each cluster its tags by decreasing score (ties: alphabetical), at most
        ``top_k``, each with a positive score.
    """
    labels = np.asarray(labels, np.int64).reshape(-1)
    n = len(labels)
    k = int(labels.max()) + 1 if n_clusters is None and n else int(n_clusters or 0)
    out: list[list[tuple[str, float]]] = [[] for _ in range(k)]
    tag_photo = np.asarray(tag_photo, np.int64).reshape(-1)
    tag_id = np.asarray(tag_id, np.int64).reshape(-1)
    n_vocab = len(vocabulary)
    if n == 0 or k == 0 or len(tag_photo) == 0 or n_vocab == 0:
        return out
    pair = np.unique(tag_photo * n_vocab + tag_id)
    tp, tt = pair // n_vocab, pair % n_vocab
    df = np.bincount(tt, minlength=n_vocab).astype(np.float64)
    p_all = df / n
    size = np.bincount(labels[labels >= 0], minlength=k).astype(np.float64)
    lab = labels[tp]
    inside = lab >= 0
    key = np.unique(lab[inside] * n_vocab + tt[inside], return_counts=True)
    ck, cnt = key[0] // n_vocab, key[0] % n_vocab
    counts = key[1].astype(np.float64)
    p_c = counts / size[ck]
    score = p_c * np.log(p_c / p_all[cnt])
    need = np.minimum(cfg.min_photos, size[ck])
    # A cluster of a fraction f of the collection cannot lift any tag above 1/f: there the
    # bar is halfway to that (a collection of one landmark still names it).
    lift_bar = np.minimum(cfg.min_lift, 0.5 * (1.0 + n / size[ck]))
    from scipy.stats import hypergeom

    p_value = hypergeom.sf(counts - 1, n, df[cnt], size[ck])
    ok = (counts >= need) & (score > 0) & (p_c >= lift_bar * p_all[cnt]) & (p_value <= cfg.max_p_value)
    ck, cnt, score = ck[ok], cnt[ok], score[ok]
    vocab = np.asarray(vocabulary, object)
    order = np.lexsort((vocab[cnt].astype(str), -score, ck))
    for i in order:
        c = int(ck[i])
        if len(out[c]) < cfg.top_k:
            out[c].append((str(vocab[cnt[i]]), float(score[i])))
    return out
