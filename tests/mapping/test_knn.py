"""kNN, case 1 (cells) and case 2 (statics outputs): a direction class and a command vector."""

from __future__ import annotations

import numpy as np
import pytest

from app.mapping.directions import PATTERNS, REST, SINGLE_DIRECTIONS
from app.mapping.fit import fit_mapping


@pytest.mark.parametrize("method", ["knn_cells", "knn_forces"])
def test_knn_classifies_holds_and_rest(method: str, train, single_test) -> None:
    rec, session = single_test
    model = fit_mapping(train, method)
    labels = model.classify(rec.forces)
    hold = session["phase"] == "hold"
    assert np.mean(labels[hold] == rec.direction[hold]) > 0.9
    rest = rec.direction == REST
    assert np.mean(labels[rest] == REST) > 0.9
    # The command is the class's sign pattern times the input norm: signs follow the class exactly.
    cmd = model.apply(rec.forces)
    pats = np.array([PATTERNS[c] for c in labels])
    np.testing.assert_array_equal(np.sign(cmd), pats)
    feats = rec.forces if method == "knn_cells" else fit_mapping(train, "statics").apply(rec.forces)
    moving = labels != REST
    np.testing.assert_allclose(np.abs(cmd[moving]).max(axis=1), np.linalg.norm(feats[moving], axis=1))
    assert set(model.training["classes"]) == {REST, *SINGLE_DIRECTIONS}
