rule capture:
    input:
        code=stage_code("capture"),
    output:
        frames=L.capture("{session}").frames_csv,
        camera=L.capture("{session}").camera_json,
        rig=L.capture("{session}").rig_json,
        # the images, for the between-workflow cache to keep (a killed capture's rerun resumes from .kept/:
        # Snakemake removes this folder first), and the simulator's truth
        images=directory(L.capture("{session}").frames_dir),
        **({"truth": directory(L.capture("{session}").truth_dir)} if SIMULATED else {}),
    log:
        L.log("capture", "{session}"),
    benchmark:
        L.benchmark("capture", "{session}")
    params:
        out=lambda wc, output: study_path(Path(output.frames).parent),
        config=job_config("capture"),
        cmd=stage("capture"),
    conda:
        CONDA_ENV
    threads: 2
    resources:
        mem_mb=3000,
        runtime=240,
    shell:
        "{params.cmd} session={wildcards.session} out_dir={params.out} > {log} 2>&1"
