rule annotate:
    input:
        frames=L.capture("train").frames_csv,
        code=stage_code("annotate"),
    output:
        L.reference,
    log:
        L.log("annotate"),
    benchmark:
        L.benchmark("annotate")
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        config=job_config("annotate"),
        cmd=stage("annotate"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.reference_capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"


rule manual:
    input:
        frames=L.capture("test").frames_csv,
        code=stage_code("manual"),
    output:
        L.manual,
    log:
        L.log("manual"),
    benchmark:
        L.benchmark("manual")
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        config=job_config("manual"),
        cmd=stage("manual"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.manual_capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"


rule labels:
    input:
        frames=L.capture("{session}").frames_csv,
        reference_frames=L.capture("train").frames_csv,
        handeye=L.handeye,
        reference=L.reference,
        code=stage_code("labels"),
    output:
        L.labels("{session}"),
    log:
        L.log("labels", "{session}"),
    benchmark:
        L.benchmark("labels", "{session}")
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        reference_capture=lambda wc, input: Path(input.reference_frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        config=job_config("labels"),
        cmd=stage("labels"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=2000,
        runtime=60,
    shell:
        "{params.cmd} session={wildcards.session} labels.capture_dir={params.capture}"
        " labels.reference_capture_dir={params.reference_capture} labels.handeye={input.handeye}"
        " labels.reference={input.reference} out_dir={params.out} > {log} 2>&1"


rule label_quality:
    input:
        test=L.labels("test"),
        manual=L.manual,
        frames=L.capture("test").frames_csv,
        code=stage_code("label_quality"),
    output:
        report(L.label_quality, caption="../report/label_quality.rst", category="Labels"),
    log:
        L.log("label_quality"),
    benchmark:
        L.benchmark("label_quality")
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        config=job_config("label_quality"),
        cmd=stage("label_quality"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.manual={input.manual} labels.manual_capture_dir={params.capture}"
        " out_dir={params.out} > {log} 2>&1"
