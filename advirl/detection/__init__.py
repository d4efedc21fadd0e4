"""Detecting adversarial demonstrations (needs the ``advirl[detect]`` extra).

* :mod:`advirl.detection.scores` — per-trajectory anomaly scores, AUROC and TPR at a fixed FPR;
* :mod:`advirl.detection.vae` — the LSTM β-VAE of thesis 6.3 (PyTorch);
* :mod:`advirl.detection.run` — all detectors on one data set, and the embedding figure;
* :mod:`advirl.detection.settings` — the VAE's settings (importable without the extra).
"""
