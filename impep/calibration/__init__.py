"""impep.calibration: the rig's calibrations, stereo [1] and binaural [2].

Contents
--------
:mod:`.stereo`             chessboard views → both cameras, the pair, rectification, σmin
:mod:`.binaural`           ``impep-calibrate binaural`` from the plan to the table
:mod:`.binaural_plan`      the plan: distances × azimuths × elevations × repetitions
:mod:`.binaural_sweep`     turn the head, play, record, extract cues, commit
:mod:`.journal`            the sweep's SQLite journal: every measurement committed
:mod:`.cue_worker`         cue extraction beside the next measurement (thread or process)
:mod:`.binaural_table`     the cue table the auditory sensor model reads
:mod:`.binaural_report`    ``--report`` pictures of a table
:mod:`.binaural_localise`  the localisation check with the table

References
----------
[1] J. F. Ferreira, P. Bessière, K. Mekhnacha, J. Lobo, J. Dias, C. Laugier, "Bayesian models
    for multimodal perception of 3D structure and motion", International Conference on
    Cognitive Systems (CogSys), Karlsruhe, 2008.
[2] C. Pinho, J. F. Ferreira, P. Bessière, J. Dias, "A Bayesian binaural system for 3D
    sound-source localisation", International Conference on Cognitive Systems (CogSys), 2008.
"""
