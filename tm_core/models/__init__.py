"""The analytic layered models, each mapping ``(stack, cos_theta_i) -> Lobes``.

``tmx`` (the default, a package: ``ordinates`` energies, a four-class lobe split on tm6's
factors), ``tm6`` (the six-flux transfer-matrix model of Randrianandrasana et al. 2021, on the
flux algebra of ``transfer``) and ``belcour`` (Belcour 2018); ``common`` holds what they share
(guarded division, the tables, the edge check, the lobe layout). The registry that names them is
:data:`tm_core.api.MODELS`. ``angular`` is not a lobe model: ``angular.solve(stack)`` gives the
whole BSDF by Fourier orders (not registered in ``MODELS``).
"""
