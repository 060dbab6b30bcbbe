"""The report's figure files: their names and captions, in page order.

``FIGURES`` names every figure once; a figure in ``PER_PROFILE`` is drawn again for each
further new profile (``transfer.also_hardware``) under a name of its own, and
:func:`figure_captions` lists them all for one config. A file is only written when its inputs
exist (report/specs.py).
"""

from __future__ import annotations

from typing import Any

__all__ = ["FIGURES", "PER_PROFILE", "figure_captions", "per_profile_name"]

# Figure file names and captions, in page order (a file is only written when its inputs exist).
FIGURES = {
    "fig2_pretrain_trajectories.png": "Fig. 2: trajectories after pretraining, every task x sensor cell (first seed)",
    "fig3_task_embedding.png": "Fig. 3: task embedding space (first seed; means with +-1 std ellipses)",
    "fig4_sensor_embedding.png": "Fig. 4: sensor (hardware) embedding space (first seed)",
    "fig5_transfer_trajectories.png": "Fig. 5: trajectories under the new sensor for all tasks "
                                      "(trained task highlighted; first seed)",
    "rollouts_new_hardware.gif": "Rollouts under every new profile, rendered by PyBullet: a few episodes each "
                                 "(trained task first; goals in the robots' colours; first seed)",
    "fig6_sensor_embedding_transfer.png": "Fig. 6: sensor embedding space with the new profile's z_e (first seed)",
    "learning_curves.png": "Pretraining learning curves: train success per cell vs env steps (band: min-max over seeds)",
    "success_pretrain.png": "Pretraining success per cell with 95% CI (all seeds)",
    "success_transfer.png": "Success under the new hardware, per task, with 95% CI (all seeds)",
    "baselines.png": "Baselines: success per task with 95% CI",
    "transfer_map.png": "Transfer over a grid of sensor biases (the config's transfer.adapter)",
    "transfer_map_paper.png": "The same map with the paper's transfer (p_rho alone), side by side",
    "transfer_map_finetune.png": "The same map with the fine-tune-everything baseline (every network trained)",
    "identification.png": "Identifying each new robot without gradient training: success on every task vs env steps "
                          "on it (q pooling, CEM, online; the p_rho transfer for reference; band: min-max over seeds)",
}

# Figures drawn again for every other new profile (transfer.also_hardware), placed right after
# their figure of the transfer target: base file name -> (file name, caption), formatted with {hw}.
PER_PROFILE = {
    "fig5_transfer_trajectories.png": ("fig5_transfer_trajectories_{hw}.png",
                                       "Fig. 5 ({hw}): trajectories under the new profile {hw} for all tasks "
                                       "(trained task highlighted; first seed)"),
}


def per_profile_name(base: str, hardware: str) -> str:
    return PER_PROFILE[base][0].format(hw=hardware)


def figure_captions(cfg: Any) -> dict[str, str]:
    """file name -> caption of every figure a run of ``cfg`` may draw, in page order: FIGURES,
    each PER_PROFILE figure followed by its copies for ``transfer.also_hardware`` (with those,
    the transfer target's caption names it too)."""
    out: dict[str, str] = {}
    for name, caption in FIGURES.items():
        out[name] = caption
        if name in PER_PROFILE and cfg.transfer.also_hardware:
            out[name] = PER_PROFILE[name][1].format(hw=cfg.transfer.hardware)
            for hw in cfg.transfer.also_hardware:
                out[per_profile_name(name, hw)] = PER_PROFILE[name][1].format(hw=hw)
    return out
