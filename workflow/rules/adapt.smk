# a trained run of the grid carried to a shifted session's domain (adapt.sessions: the session whose
# frames it learns from -> the test split it is evaluated on): adapt/{session}/{run}/{mode}-k{k}/, a run
# folder like the grid's (eegexp/stages/adapt.py)
ADAPT_RUN = L.adapt_run("{session}", RUN, "{mode}-k{k}")
ADAPT_JOB = f"{{session}}.{RUN}.{{mode}}-k{{k}}"


# a shifted session's manual labels (the only labels a real subject has): annotations/{session}/manual.csv
use rule manual as manual_session with:
    input:
        frames=L.capture("{session}").frames_csv,
        code=stage_code("manual"),
    output:
        L.manual_of("{session}"),
    log:
        L.log("manual", "{session}"),
    benchmark:
        L.benchmark("manual", "{session}")


rule adapt:
    input:
        source=L.run(RUN).model,
        frames=L.capture("{session}").frames_csv,
        labels=lambda wc: L.labels(wc.session) if wc.mode == "reference" else L.manual_of(wc.session),
        code=stage_code("adapt"),
    output:
        model=ADAPT_RUN.model,
        history=ADAPT_RUN.history,
        summary=ADAPT_RUN.summary,
    log:
        L.log("adapt", ADAPT_JOB),
    benchmark:
        L.benchmark("adapt", ADAPT_JOB)
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output.model).parent,
        k=lambda wc: "null" if wc.k == "all" else wc.k,
        labels=lambda wc, input: ("adapt.labels=" if wc.mode == "reference" else "adapt.manual=") + input.labels,
        config=job_config("adapt"),
        cmd=stage("adapt"),
    conda:
        CONDA_ENV
    threads: CFG.grid.threads
    resources:
        gpu=1,
        mem_mb=8000,
        runtime=120,
    shell:
        "{params.cmd} session={wildcards.session} model={wildcards.arch} modality={wildcards.modality}"
        " target={wildcards.target} adapt.source={input.source} adapt.capture_dir={params.capture} {params.labels}"
        " adapt.method.mode={wildcards.mode} adapt.method.k={params.k} out_dir={params.out} > {log} 2>&1"


# an adapted run on its session's test split: metrics.{split}.json, predictions.{split}.parquet in its folder
use rule evaluate as evaluate_adapted with:
    input:
        model=ADAPT_RUN.model,
        dataset=L.dataset("{split}").meta,
        calibration=L.dataset("train").meta,
        manual=L.manual,
        truth=lambda wc: truth_of(wc.split),
        code=stage_code("evaluate"),
    output:
        metrics=ADAPT_RUN.metrics_of("{split}"),
        predictions=ADAPT_RUN.predictions_of("{split}"),
    log:
        L.log("evaluate", f"{ADAPT_JOB}.{{split}}"),
    benchmark:
        L.benchmark("evaluate", f"{ADAPT_JOB}.{{split}}")
    params:
        dataset=lambda wc, input: Path(input.dataset).parent,
        calibration=lambda wc, input: Path(input.calibration).parent,
        out=lambda wc, output: Path(output.metrics).parent,
        config=job_config("evaluate"),
        cmd=stage("evaluate"),
        split=lambda wc: Command(f"evaluate.split={wc.split}"),
