"""`placerec eval --retrieval` (service/retrieval_eval.py): the dense protocol's split, Recall@K and the
ranking choice on hand-made scores, the "global" ranking a model folder may ship (served without the
reranker), the verified-first orders (measured and served), and one real run on a shared sequence that
writes the choice into a model folder copy."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from model.ranking import RankingConfig, final_scores
from service.cli.app import app
from service.reloc_eval import SceneSpecError
from service.retrieval_eval import (
    DenseProtocol,
    SceneScores,
    choose_ranking,
    ordered,
    recall,
    scene_figures,
)


def test_the_dense_protocol_maps_every_third_frame_of_the_first_60_percent() -> None:
    map_idx, query_idx = DenseProtocol().split(100)
    assert map_idx == list(range(0, 60, 3))
    assert query_idx == list(range(60, 100, 4))
    assert not set(map_idx) & set(query_idx)


@pytest.mark.parametrize(
    "kwargs",
    [{"map_fraction": 0.0}, {"map_fraction": 1.0}, {"map_every": 0}, {"query_every": 0}, {"top_n": 0}],
)
def test_a_bad_dense_protocol_raises(kwargs: dict) -> None:
    with pytest.raises(SceneSpecError):
        DenseProtocol(**kwargs)


def _scores(
    coverage: list[list[float]],
    cosine: list[list[float]],
    local: list[list[float]],
    verified: list[int] | None = None,
    localized: list[bool] | None = None,
) -> SceneScores:
    """Queries against a map, every map frame a candidate (top_n = M); `verified`: per query the map
    frame whose keypoints gave the pose on the global order (-1: none), `localized`: whether that answer
    was LOCALIZED; the pose stage on the r_s order gives no pose here."""
    cov, cos = np.asarray(coverage, dtype=float), np.asarray(cosine, dtype=float)
    cands = np.argsort(-cos, axis=1, kind="stable")
    loc = np.take_along_axis(np.asarray(local, dtype=float), cands, axis=1)
    q, m = cov.shape
    return SceneScores(
        "s",
        [f"m{j}" for j in range(m)],
        [f"q{i}" for i in range(q)],
        cov,
        cos,
        cands,
        loc,
        [1.0],
        [1.0],
        cov.ravel(),
        cos.ravel(),
        {"global": np.asarray([-1] * q if verified is None else verified), "local": np.full(q, -1)},
        {
            "global": np.asarray([False] * q if localized is None else localized, dtype=bool),
            "local": np.zeros(q, dtype=bool),
        },
    )


# Query 0: the best frame by overlap (m1, 0.7) is second by cosine; the reranker puts it first.
# Query 1: retrieval is right (m0, 0.5); the reranker prefers m2, which overlaps by only 0.1.
COVERAGE = [[0.3, 0.7, 0.0], [0.5, 0.0, 0.1]]
COSINE = [[0.99, 0.98, 0.5], [0.99, 0.5, 0.98]]
LOCAL = [[0.2, 0.9, 0.1], [0.3, 0.1, 0.8]]


def test_recall_counts_only_queries_with_a_positive_at_the_threshold() -> None:
    s = _scores(COVERAGE, COSINE, LOCAL)
    glob = ordered(s, RankingConfig(mode="global"))
    assert glob.tolist() == [[0, 1, 2], [0, 2, 1]]
    assert recall(s, glob, 0.2, 1) == (1.0, 2)  # both queries' top frame overlaps > 20 %
    assert recall(s, glob, 0.6, 1) == (0.0, 1)  # only query 0 has a positive at 60 %; m0 is not one
    assert recall(s, glob, 0.6, 2) == (1.0, 1)
    local = ordered(s, RankingConfig(mode="local"))
    assert local.tolist() == [[1, 0, 2], [2, 0, 1]]
    assert recall(s, local, 0.2, 1) == (0.5, 2)
    assert recall(s, local, 0.6, 1) == (1.0, 1)
    assert np.isnan(recall(s, glob, 0.9, 1)[0])


def test_the_choice_never_takes_an_order_below_global_at_some_threshold() -> None:
    # local wins at 60 % but loses at 20 %: global (which never loses to itself) is chosen.
    name, cfg, figures = choose_ranking([_scores(COVERAGE, COSINE, LOCAL)])
    assert figures["local"]["60"] > figures["global"]["60"]
    assert figures["local"]["20"] < figures["global"]["20"]
    assert name == "global" and cfg.mode == "global"


def test_the_choice_takes_a_reranker_that_is_better_and_never_worse() -> None:
    # The same queries, but the reranker is right on query 1 too: local and some fused weights win.
    local = [[0.2, 0.9, 0.1], [0.9, 0.1, 0.3]]
    name, cfg, figures = choose_ranking([_scores(COVERAGE, COSINE, local)])
    assert name != "global" and cfg.mode in ("local", "fused")
    for t in ("20", "40", "60"):
        assert figures[name][t] >= figures["global"][t]
    assert sum(figures[name][t] for t in ("20", "40", "60")) > sum(
        figures["global"][t] for t in ("20", "40", "60")
    )


def test_ties_keep_the_retrieval_order() -> None:
    name, _, _ = choose_ranking([_scores(COVERAGE, COSINE, COSINE)])
    assert name == "global"


def test_the_verified_orders_put_the_frame_that_gave_the_pose_first() -> None:
    # Query 0's pose came from m1 (LOCALIZED), query 1's from m2 (not LOCALIZED).
    s = _scores(COVERAGE, COSINE, LOCAL, verified=[1, 2], localized=[True, False])
    pose = ordered(s, RankingConfig(mode="global", verified_first="pose"))
    assert pose.tolist() == [[1, 0, 2], [2, 0, 1]]
    localized = ordered(s, RankingConfig(mode="global", verified_first="localized"))
    assert localized.tolist() == [[1, 0, 2], [0, 2, 1]]
    assert ordered(s, RankingConfig(mode="local", verified_first="pose")).tolist() == [[1, 0, 2], [2, 0, 1]]
    with pytest.raises(ValueError, match="orders only"):
        ordered(s, RankingConfig(mode="fused", verified_first="pose"))


def test_the_choice_takes_a_verified_order_that_is_better_and_never_worse() -> None:
    s = _scores(COVERAGE, COSINE, LOCAL, verified=[1, -1], localized=[True, False])
    name, cfg, figures = choose_ranking([s])
    assert figures["global+pose"]["60"] == 1.0 > figures["global"]["60"]
    assert figures["global+pose"]["20"] == figures["global"]["20"]
    assert name == "global+pose" and cfg == RankingConfig(mode="global", verified_first="pose")


def test_a_fused_order_with_its_pose_stage_measured_is_a_verified_candidate() -> None:
    # The pose stage on the fused@0.5 order gave query 1's pose from m0 (retrieval's right answer):
    # fused@0.5 alone loses query 1 at 20 %, fused@0.5+pose wins it back and keeps query 0 at 60 %.
    s = _scores(COVERAGE, COSINE, LOCAL)
    s.verified["fused@0.5"] = np.asarray([1, 0])
    s.verified_localized["fused@0.5"] = np.asarray([True, True])
    fused = RankingConfig(mode="fused", global_weight=0.5)
    assert ordered(s, fused)[:, 0].tolist() == [1, 2]
    assert ordered(s, RankingConfig(mode="fused", global_weight=0.5, verified_first="pose"))[
        :, 0
    ].tolist() == [1, 0]
    name, cfg, figures = choose_ranking([s])
    assert figures["fused@0.5"]["20"] < figures["global"]["20"] == figures["fused@0.5+pose"]["20"] == 1.0
    assert figures["fused@0.5+pose"]["60"] == 1.0 > figures["global"]["60"]
    assert "fused@0.6+pose" not in figures  # its pose stage was not measured
    assert cfg.verified_first in ("pose", "localized") and figures[name]["60"] == 1.0
    assert scene_figures(s, cfg)["60"]["served"]["r1"] == 1.0


def test_orders_tied_on_recall_are_told_apart_by_the_coverage_of_their_first_answer() -> None:
    # Retrieval's first frame overlaps by 65 %, so it is right at every threshold; the overlap order
    # (measured on the global order) puts the 90 % frame first: the same R@1, a better first answer.
    s = _scores([[0.65, 0.9, 0.0]], [[0.99, 0.98, 0.5]], [[0.5, 0.5, 0.5]], verified=[0], localized=[True])
    s.overlap_order["global"] = np.asarray([[1, 0, 2]])
    name, cfg, figures = choose_ranking([s])
    for t in ("20", "40", "60"):
        assert figures["global+pose_overlap"][t] == figures["global"][t] == 1.0
    assert figures["global+pose_overlap"]["first_coverage"] == 0.9 > figures["global"]["first_coverage"]
    assert name == "global+pose_overlap"
    assert cfg == RankingConfig(mode="global", verified_first="pose", pose_order="overlap")
    # Without the overlap order every order ties with global, which keeps the retrieval order.
    assert (
        choose_ranking([_scores([[0.65, 0.9, 0.0]], [[0.99, 0.98, 0.5]], [[0.5, 0.5, 0.5]])])[0] == "global"
    )


def test_an_unknown_verified_first_is_refused() -> None:
    with pytest.raises(ValueError, match="verified_first"):
        RankingConfig(mode="global", verified_first="always")  # type: ignore[arg-type]


def test_scene_figures_report_chance_best_of_n_and_the_descriptor_auc() -> None:
    s = _scores(COVERAGE, COSINE, LOCAL)
    fig = scene_figures(s, RankingConfig(mode="fused", global_weight=0.5))
    assert fig["20"]["counted_queries"] == 2
    assert fig["20"]["chance"] == pytest.approx((2 / 3 + 1 / 3) / 2)
    assert fig["60"]["best_of_n"] == 1.0
    # The one positive pair (0.7) has cosine 0.98; negatives (< 10 %) 0.5, 0.5: always ordered right.
    assert fig["descriptor"]["auc"] == 1.0


def test_the_global_mode_scores_by_the_cosine() -> None:
    g, r = np.array([0.9, 0.8]), np.array([0.1, 0.7])
    assert final_scores(g, r, RankingConfig(mode="global")).tolist() == [0.9, 0.8]


def _eval(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["eval", *args])
    return result.exit_code, result.output


def _retrieval_report(out, *args: str) -> dict:
    """`placerec eval --retrieval ARGS --out OUT` (it must succeed) and its report."""
    code, text = _eval("--retrieval", *args, "--out", str(out))
    assert code == 0, text
    return json.loads((out / "report.json").read_text())


def test_retrieval_and_pose_together_exit_2() -> None:
    code, out = _eval("--retrieval", "--pose", "--scene", "a=tum:/nowhere")
    assert code == 2 and "--retrieval and --pose" in out


def test_write_ranking_without_a_choice_scene_exits_2(tmp_path) -> None:
    code, out = _eval("--retrieval", "--write-ranking", "--scene", "a=tum:/nowhere", "--out", str(tmp_path))
    assert code == 2 and "--choose-ranking-on" in out


@pytest.mark.slow
@pytest.mark.data
def test_a_real_run_writes_the_chosen_ranking_and_the_service_follows_it(
    shared_data, trained_model, tmp_path
) -> None:
    model = tmp_path / "model"
    shutil.copytree(trained_model, model)
    seq = shared_data / "tum/rgbd_dataset_freiburg3_cabinet_keyframes"
    out = tmp_path / "report"
    report = _retrieval_report(
        out,
        "--scene",
        f"cabinet=tum:{seq}",
        "--choose-ranking-on",
        "cabinet",
        "--write-ranking",
        "--model-dir",
        str(model),
    )
    fig = report["results"]["cabinet"]
    assert fig["map_frames"] == 12 and fig["queries"] == 6  # 58 frames: 0..33 step 3; 35..57 step 4
    sidecar = json.loads((model / "reranker.onnx.json").read_text())
    chosen = report["choice"]["order"]
    assert sidecar["ranking_provenance"]["chosen"] == chosen
    assert sidecar["ranking"]["mode"] == report["choice"]["ranking"]["mode"]
    # On the scene it was chosen on, the served order is never below retrieval.
    for t in ("20", "40", "60"):
        served, glob = fig[t]["served"]["r1"], fig[t]["global"]["r1"]
        assert np.isnan(glob) or served >= glob
    assert (out / "descriptor_cosines.png").is_file() and (out / "recall_at_k.png").is_file()


def test_a_model_folder_that_ships_the_global_ranking_is_served_in_retrieval_order(
    model_dir, make_app, tmp_path
) -> None:
    from wire_frames import query_of, synthetic_frame

    from model.ranking import write_ranking

    model = tmp_path / "model"
    shutil.copytree(model_dir, model)
    write_ranking(model, RankingConfig(mode="global"), {"chosen": "global", "test": True})
    client = make_app(model_dir=model)
    assert client.post("/v1/maps", json={"map_id": "office"}).status_code == 201
    frames = [synthetic_frame(seed, frame_id=f"f{seed}") for seed in range(4)]
    assert client.post("/v1/maps/office/frames", json={"frames": frames}).status_code == 200
    body = client.post(
        "/v1/maps/office/localize", json={**query_of(frames[1]), "top_n": 4, "top_k": 4, "return_pose": False}
    ).json()
    scores = [m["score"] for m in body["matches"]]
    assert scores == [m["global_score"] for m in body["matches"]]
    assert scores == sorted(scores, reverse=True) and body["matches"][0]["frame_id"] == "f1"


@pytest.mark.slow
@pytest.mark.data
def test_a_model_folder_whose_ranking_puts_the_verified_frame_first_answers_so(
    trained_model, teddy, make_app, tmp_path
) -> None:
    """The dense protocol's teddy map (every 3rd frame of the first 60 %) over REST with verified_first="pose":
    the frame whose keypoints gave the pose leads the matches, the rest keep their score order, and on
    some query that is not the best-scored frame (measured: the promotion changes R@1 on this map)."""
    from wire_frames import assert_served_order, frame_body, query_of

    from model.ranking import write_ranking

    model = tmp_path / "model"
    shutil.copytree(trained_model, model)
    write_ranking(model, RankingConfig(mode="global", verified_first="pose"), {"chosen": "global+pose"})
    client = make_app(model_dir=model)
    assert client.post("/v1/maps", json={"map_id": "teddy"}).status_code == 201
    map_idx, query_idx = DenseProtocol().split(len(teddy))
    frames = [frame_body(teddy[i]) for i in map_idx]
    for i in range(0, len(frames), 10):
        assert client.post("/v1/maps/teddy/frames", json={"frames": frames[i : i + 10]}).status_code == 200
    promoted = 0
    for i in query_idx:
        body = client.post("/v1/maps/teddy/localize", json={**query_of(frame_body(teddy[i])), "top_k": 5})
        assert body.status_code == 200, body.text
        answer = body.json()
        assert_served_order(answer, f"query {i}")
        evidence, scores = answer["evidence"], [m["score"] for m in answer["matches"]]
        if evidence["method"] == "keypoints" and evidence["candidate"] is not None:
            assert answer["matches"][0]["frame_id"] == evidence["candidate"]
            if scores[0] < max(scores) and not promoted:
                # Asked for one match only, the verified frame still answers (not the best-scored one).
                one = client.post(
                    "/v1/maps/teddy/localize", json={**query_of(frame_body(teddy[i])), "top_k": 1}
                )
                assert [m["frame_id"] for m in one.json()["matches"]] == [evidence["candidate"]]
            promoted += scores[0] < max(scores)
    assert promoted >= 1


@pytest.mark.slow
@pytest.mark.data
def test_a_model_folder_that_orders_by_overlap_under_the_pose_answers_so(
    trained_model, teddy, make_app, tmp_path
) -> None:
    """The dense teddy map over REST with pose_order "overlap": after a keypoint pose the matches are the
    retrieved frames reordered, and the first one overlaps the query (ground truth) at least as much,
    summed over the queries, as retrieval's first; on some query it is another frame."""
    from wire_frames import frame_body, query_of

    from model.data.build.frameoverlap import coverage
    from model.data.build.voxelsets import frame_voxel_set
    from model.ranking import write_ranking

    model = tmp_path / "model"
    shutil.copytree(trained_model, model)
    ranking = RankingConfig(mode="global", verified_first="pose", pose_order="overlap")
    write_ranking(model, ranking, {"chosen": "global+pose_overlap"})
    client = make_app(model_dir=model)
    assert client.get("/readyz").json()["in_force"]["ranking"]["pose_order"] == "overlap"
    assert client.post("/v1/maps", json={"map_id": "teddy"}).status_code == 201
    map_idx, query_idx = DenseProtocol().split(len(teddy))
    frames = [frame_body(teddy[i]) for i in map_idx]
    for i in range(0, len(frames), 10):
        assert client.post("/v1/maps/teddy/frames", json={"frames": frames[i : i + 10]}).status_code == 200
    voxels = {body["frame_id"]: frame_voxel_set(teddy[i]) for body, i in zip(frames, map_idx, strict=True)}
    served_first, retrieval_first, reordered = 0.0, 0.0, 0
    for i in query_idx:
        answer = client.post(
            "/v1/maps/teddy/localize", json={**query_of(frame_body(teddy[i])), "top_n": 20, "top_k": 20}
        ).json()
        if answer["evidence"]["method"] != "keypoints" or answer["evidence"]["candidate"] is None:
            continue
        ids = [m["frame_id"] for m in answer["matches"]]
        by_score = [m["frame_id"] for m in sorted(answer["matches"], key=lambda m: -m["global_score"])]
        assert len(ids) == 20 and sorted(ids) == sorted(by_score)
        overlaps = [m["overlap"] for m in answer["matches"]]
        assert overlaps == sorted(overlaps, reverse=True) and 0.0 <= overlaps[-1] <= overlaps[0] <= 1.0
        query = frame_voxel_set(teddy[i])
        served_first += coverage(query, voxels[ids[0]])
        retrieval_first += coverage(query, voxels[by_score[0]])
        reordered += ids != by_score
    assert reordered >= 1
    assert served_first >= retrieval_first


@pytest.mark.slow
@pytest.mark.data
def test_the_overlap_order_holds_in_map_coordinates_far_from_the_origin(
    trained_model, teddy, make_app, tmp_path
) -> None:
    """The same teddy frames in a map whose frame is 600 km off (a fleet's UTM coordinates): localize
    answers the same matches in the same order with the same overlaps (the shipped model orders by
    overlap), and the pose is the near map's, shifted."""
    from wire_frames import frame_body, query_of

    offset = 6e5
    client = make_app(model_dir=trained_model)
    answers = {}
    for name, shift in (("near", 0.0), ("far", offset)):
        assert client.post("/v1/maps", json={"map_id": name}).status_code == 201
        frames = []
        for i in range(0, 60, 3):
            body = frame_body(teddy[i])
            body["pose"][3] += shift
            frames.append(body)
        for i in range(0, len(frames), 10):
            assert (
                client.post(f"/v1/maps/{name}/frames", json={"frames": frames[i : i + 10]}).status_code == 200
            )
        answer = client.post(
            f"/v1/maps/{name}/localize", json={**query_of(frame_body(teddy[64])), "top_n": 20, "top_k": 20}
        )
        assert answer.status_code == 200, answer.text
        answers[name] = answer.json()
    near, far = answers["near"], answers["far"]
    assert near["evidence"]["method"] == "keypoints" and near["status"] == "LOCALIZED"
    assert [m["frame_id"] for m in far["matches"]] == [m["frame_id"] for m in near["matches"]]
    np.testing.assert_allclose(
        [m["overlap"] for m in far["matches"]], [m["overlap"] for m in near["matches"]], atol=0.01
    )
    shifted = np.asarray(near["pose"]).reshape(4, 4)
    shifted[0, 3] += offset
    np.testing.assert_allclose(np.asarray(far["pose"]).reshape(4, 4), shifted, atol=1e-4)


@pytest.mark.slow
@pytest.mark.data
def test_the_database_protocol_maps_the_dominating_keyframes_beside_procedural_distractors(
    shared_data, model_dir, tmp_path
) -> None:
    """fr3/cabinet as `placerec eval --data` splits it (38 keyframes: 4 database frames, 34 queries),
    served, with one procedural scene's database frames in the map; a distractor is never a positive."""
    seq = shared_data / "tum/rgbd_dataset_freiburg3_cabinet_keyframes"
    report = _retrieval_report(
        tmp_path / "report",
        *("--protocol", "database", "--procedural-distractors", "1"),
        *("--scene", f"cabinet=tum:{seq}", "--model-dir", str(model_dir)),
    )
    assert report["protocol"]["name"] == "DatabaseProtocol" and report["protocol"]["distractors"] == 1
    fig = report["results"]["cabinet"]
    assert fig["queries"] == 34 and fig["map_frames"] > 4
    # As in the dataset protocol: 30 of the 34 queries have a database frame overlapping them by > 20 %.
    assert fig["20"]["counted_queries"] == 30
    for t in ("20", "40", "60"):
        # Chance is the share of positives among all map frames: only the 4 cabinet frames can be ones.
        assert fig[t]["chance"] <= 4 / fig["map_frames"] + 1e-9


def test_an_unknown_retrieval_protocol_exits_2(tmp_path) -> None:
    code, out = _eval(
        "--retrieval", "--protocol", "sparse", "--scene", "a=tum:/nowhere", "--out", str(tmp_path)
    )
    assert code == 2 and "'dense' or 'database'" in out
