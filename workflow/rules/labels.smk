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
        capture=lambda wc, input: study_path(Path(input.frames).parent),
        out=lambda wc, output: study_path(Path(output[0]).parent),
        config=job_config("annotate"),
        cmd=stage("annotate"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.reference_capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"


# a session of another phantom has a reference annotation of its own: annotations/{session}/
use rule annotate as annotate_session with:
    input:
        frames=L.capture("{session}").frames_csv,
        code=stage_code("annotate"),
    output:
        L.reference_of("{session}"),
    log:
        L.log("annotate", "{session}"),
    benchmark:
        L.benchmark("annotate", "{session}")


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
        capture=lambda wc, input: study_path(Path(input.frames).parent),
        out=lambda wc, output: study_path(Path(output[0]).parent),
        config=job_config("manual"),
        cmd=stage("manual"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.manual_capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"


PHANTOM = [L.phantom_model, L.phantom_electrodes] if USES_PHANTOM else []
LABEL_THREADS = 2 if CFG.labels.refine.method != "none" else 1  # frames registered side by side


rule phantom:
    input:
        frames=L.capture("train").frames_csv,
        handeye=L.handeye,
        reference=L.reference,
        code=stage_code("phantom"),
    output:
        L.phantom_model,
        L.phantom_electrodes,
    log:
        L.log("phantom"),
    benchmark:
        L.benchmark("phantom")
    params:
        capture=lambda wc, input: study_path(Path(input.frames).parent),
        out=lambda wc, output: study_path(Path(output[0]).parent),
        config=job_config("phantom"),
        cmd=stage("phantom"),
    threads: 2
    conda:
        CONDA_ENV
    resources:
        mem_mb=3000,
        runtime=60,
    shell:
        "{params.cmd} labels.reference_capture_dir={params.capture} labels.handeye={input.handeye}"
        " labels.reference={input.reference} labels.workers={threads} out_dir={params.out} > {log} 2>&1"


# the phantom of another phantom's session, from its own reference annotation
use rule phantom as phantom_session with:
    input:
        frames=L.capture("{session}").frames_csv,
        handeye=L.handeye,
        reference=L.reference_of("{session}"),
        code=stage_code("phantom"),
    output:
        L.phantom_dir_of("{session}").model,
        L.phantom_dir_of("{session}").electrodes,
    log:
        L.log("phantom", "{session}"),
    benchmark:
        L.benchmark("phantom", "{session}")


rule labels:
    input:
        frames=L.capture("{session}").frames_csv,
        reference_frames=lambda wc: reference_of(wc.session)[1],
        handeye=L.handeye,
        reference=lambda wc: reference_of(wc.session)[0],
        phantom=lambda wc: phantom_of(wc.session),
        code=stage_code("labels"),
    output:
        L.labels("{session}"),
        L.registration("{session}"),
    log:
        L.log("labels", "{session}"),
    benchmark:
        L.benchmark("labels", "{session}")
    params:
        capture=lambda wc, input: study_path(Path(input.frames).parent),
        reference_capture=lambda wc, input: study_path(Path(input.reference_frames).parent),
        out=lambda wc, output: study_path(Path(output[0]).parent),
        phantom=lambda wc: study_path(L.phantom_dir_of(reference_session(CFG, wc.session)).path),
        config=job_config("labels"),
        cmd=stage("labels"),
    threads: LABEL_THREADS
    conda:
        CONDA_ENV
    resources:
        mem_mb=2000,
        runtime=60,
    shell:
        "{params.cmd} session={wildcards.session} labels.capture_dir={params.capture}"
        " labels.reference_capture_dir={params.reference_capture} labels.handeye={input.handeye}"
        " labels.reference={input.reference} labels.phantom={params.phantom} labels.workers={threads}"
        " out_dir={params.out} > {log} 2>&1"


rule label_quality:
    input:
        test=L.labels("test"),
        registration=L.registration("test"),
        manual=L.manual,
        frames=L.capture("test").frames_csv,
        reference_frames=L.capture("train").frames_csv,
        handeye=L.handeye,
        reference=L.reference,
        phantom=PHANTOM,
        code=stage_code("label_quality"),
    output:
        report(L.label_quality, caption="../report/label_quality.rst", category="Labels"),
        report(L.label_quality_figure, caption="../report/label_quality.rst", category="Labels"),
    log:
        L.log("label_quality"),
    benchmark:
        L.benchmark("label_quality")
    params:
        capture=lambda wc, input: study_path(Path(input.frames).parent),
        out=lambda wc, output: study_path(Path(output[0]).parent),
        reference_capture=lambda wc, input: study_path(Path(input.reference_frames).parent),
        phantom=lambda wc: study_path(L.phantom),
        config=job_config("label_quality"),
        cmd=stage("label_quality"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.manual={input.manual} labels.manual_capture_dir={params.capture}"
        " labels.reference_capture_dir={params.reference_capture} labels.handeye={input.handeye}"
        " labels.reference={input.reference} labels.phantom={params.phantom} out_dir={params.out} > {log} 2>&1"
