"""Identification of the vehicle's and the arm's rigid-body and hydrodynamic parameters from
logged runs (``uvms-opt identify``) and the excitation scenario to record them (``uvms-opt
excite``).

:mod:`~uvms_opt.identify.parameters` (the identifiable parameters, their names, units and bounds,
and how each one edits a problem and its file), :mod:`~uvms_opt.identify.data` (a run's logs
smoothed and differentiated into inverse-dynamics samples), :mod:`~uvms_opt.identify.bag` (a
ROS 2 bag read through a mapping file into the same logs), :mod:`~uvms_opt.identify.regressor`
(the regressor of the vehicle and joint rows of the inverse dynamics, by differences of the
model), :mod:`~uvms_opt.identify.estimate` (bounded least squares, M_A >= 0, standard errors, the
parameters the data cannot identify), :mod:`~uvms_opt.identify.excite` (the excitation scenario),
:mod:`~uvms_opt.identify.refine` (the output-error refinement by multiple shooting, ``--refine``),
:mod:`~uvms_opt.identify.validate` (multi-step prediction of held-out runs),
:mod:`~uvms_opt.identify.report` (the result file and its ``uvms-opt report`` page).
"""
