"""The paper reproduction (``skyweave reproduce``, issue 17), one module per job:

* :mod:`.runs` - the missions (single runs of every variant, Monte Carlo sets over seeds);
* :mod:`.stats` - 95 % intervals and paired tests;
* :mod:`.awpf` - AWPF vs its references (shipped training logs, paired evaluation);
* :mod:`.complexity` - cost against P (eq. 23-24, VFEO); :mod:`.overhead` - ISAC traffic vs 2 C_t (P-1);
* :mod:`.figures_mission`, :mod:`.figures_sensing`, :mod:`.figures_awpf` - the figures (:mod:`.plotting`);
* :mod:`.table` - the table with row kinds; :mod:`.page` - docs/reproduction.md; :mod:`.cli` - the command.
"""
