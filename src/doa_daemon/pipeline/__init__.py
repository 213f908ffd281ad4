"""The per-frame chain, by stage: pure numerical kernels and their thin owners.

=====================  ===============================================================
package / module       what it owns
=====================  ===============================================================
:mod:`.detection`      a frame's points -> candidates (paper IV-B): :class:`Detector`
:mod:`.tracking`       candidates -> tracks, SAFE-IMM + GNN (IV-C): :class:`Tracker`
:mod:`.avoidance`      tracks + ego -> the evasive acceleration (IV-D): :class:`Avoider`
:mod:`.chain`          the three in order, once per frame: :class:`Chain`
:mod:`.frames`         radar / body / local-NED conventions (shared)
:mod:`.ego`            the ego state as the stages see it (shared)
:mod:`.latency`        the letter's stage names and histograms (shared)
:mod:`.chi2`           chi-square quantiles for the gates (shared)
=====================  ===============================================================

Imports run one way: ``chain`` -> the stages -> the shared modules; a stage never
imports another stage. Each stage's ``__init__`` is its public API.
"""
