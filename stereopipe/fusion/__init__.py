"""The learned fusion of CFP-Net and SGM (``--method fusion``): features, model, matcher, training.

Submodules: :mod:`~stereopipe.fusion.features` (per-pixel evidence), :mod:`~stereopipe.fusion.model`
(the small CNN), :mod:`~stereopipe.fusion.matcher` (:class:`LearnedFusionMatcher`),
:mod:`~stereopipe.fusion.weights` (files and their validation record), :mod:`~stereopipe.fusion.data`
and :mod:`~stereopipe.fusion.train` (training on the training families). Importing this package loads
nothing heavy; import the submodule you need.
"""
