"""End to end: generated episodes -> train the small FINO-Net -> it detects failures better than the majority class.

40 low-resolution Panda episodes (64x64 at 5 fps; place and put_on, half of them with an injected drop; labels
are what the physics gave) are generated headless, the ``small`` config is trained with early stopping on the validation
split, and the held-out (test split) class-weighted F1 must beat the majority-class baseline by at least 0.10.
Training uses one torch thread beside one loader worker: the two cores of the CI machine, not oversubscribed.
"""
import time

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]

N_PER_TASK = 20          # 40 episodes: reference split -> 24 train, 4 val, 12 test with the seed below
EPOCHS = 25
PATIENCE = 10


def test_small_finonet_beats_the_majority_class_on_generated_episodes(tmp_path):
    from fino_sim.data.generate import GenerateConfig, generate
    from fino_sim.detector.train import TrainOptions, run

    t0 = time.perf_counter()
    config = GenerateConfig(tasks="place,put_on", n=N_PER_TASK, out=str(tmp_path / "data"), failure_rate=0.5,
                            modes="drop", robot="Panda", size=64, fps=5.0, seed=0, workers=2)
    summary = generate(config, progress=False)
    t_gen = time.perf_counter() - t0
    assert summary["complete"] == 2 * N_PER_TASK
    res = run(TrainOptions(data=str(tmp_path / "data"), out=str(tmp_path / "run"), config="small", epochs=EPOCHS,
                           patience=PATIENCE, seed=0, progress=False, num_workers=1, threads=1))
    wall = time.perf_counter() - t0
    test = res["test"]["overall"]
    sizes = {s: res["splits"][s]["n"] for s in ("train", "val", "test")}
    print(f"generate {t_gen:.0f} s, total {wall:.0f} s; splits {sizes}; best epoch {res['best_epoch']} of "
          f"{res['epochs_run']}; test weighted F1 {test['f1']:.3f}, majority {test['majority']['f1']:.3f}, "
          f"AUROC {test['auroc']}")
    assert sum(sizes.values()) == 2 * N_PER_TASK and min(sizes.values()) > 0
    assert test["f1"] >= test["majority"]["f1"] + 0.10, res["test"]
