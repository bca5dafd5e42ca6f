"""Labels (paper 2.2): the reference annotation carried to every frame by eq. (1)-(2)
(:mod:`.transfer`), each frame registered to a model of the phantom (:mod:`.registration`), each
electrode found again in many views (:mod:`.views`), and how good the labels are (:mod:`.quality`)."""
