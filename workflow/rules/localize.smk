# a subject's montage from each session of localize.sessions: the network of localize.run on its frames
# (localize.source network; labels: the session's generated labels), registered from depth and colour,
# fused, in the head frame (eegexp/localize/)
rule localize:
    input:
        points=lambda wc: L.labels(wc.session) if CFG.localize.source == "labels" else L.run(CFG.localize.run).model,
        frames=L.capture("{session}").frames_csv,
        # localize.runtime=auto chooses from the run's evaluation (its runtimes' latencies and MAE)
        metrics=lambda wc: [L.run(CFG.localize.run).metrics]
        if CFG.localize.source == "network" and CFG.localize.runtime == "auto" else [],
        # the run's training frames: the int8 runtimes' ranges, and the held-out frames its fiducials' error is
        # measured on
        dataset=lambda wc: [L.dataset("train").meta] if CFG.localize.source == "network" else [],
        # localize.depth_offset: the calibration's measured depth offset taken out of the session's depth
        handeye=[CFG.localize.handeye] if CFG.localize.depth_offset else [],
        code=stage_code("localize"),
    output:
        montage=L.localize("{session}").montage,
        table=L.localize("{session}").markdown,
        figure=report(L.localize("{session}").figure, caption="../report/montage.rst", category="Montage",
                      subcategory="{session}"),
        summary=L.localize("{session}").summary,
    log:
        L.log("localize", "{session}"),
    benchmark:
        L.benchmark("localize", "{session}")
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output.summary).parent,
        config=job_config("localize"),
        cmd=stage("localize"),
        points=lambda wc, input: ("localize.labels=" if CFG.localize.source == "labels" else "localize.model=")
        + input.points,
    conda:
        CONDA_ENV
    threads: 2
    resources:
        mem_mb=3000,
        runtime=30,
    shell:
        "{params.cmd} session={wildcards.session} localize.input={params.capture} {params.points}"
        " out_dir={params.out} > {log} 2>&1"
