"""A vision-language model through Hugging Face transformers (``vlm-v1``).

Loads Qwen2.5-VL, or any ``AutoModelForImageTextToText`` model, from a local folder (never a
hub), asks the state-aware prompt (:mod:`medvla_policy.prompt`) with both camera views, and decodes
greedily or by sampling, optionally under a grammar (:mod:`medvla_policy.model.grammar`):

* ``constraint="off"``: free text;
* ``constraint="syntax"``: a triplet naming one of the spec's functions;
* ``constraint="state"`` (default): a triplet naming a function in F(s_t) as the model is
  shown it (in ``vision`` mode the projection the prompt shows, never the measured F(s_t)).

The reply's ``raw`` is exactly the decoded text (trailing stop tokens removed, special tokens
kept), parsed by the kernel. Failures while generating are replies with ``error`` set, never
exceptions; configuration mistakes raise when the proposer is built.

torch, transformers, xgrammar (and numpy, for the ROI) load when the proposer is built.

Example:
    >>> from medvla_policy.model.tiny import make_tiny_vlm  # doctest: +SKIP
    >>> path = make_tiny_vlm("/tmp/tiny-vlm")  # doctest: +SKIP
    >>> proposer = HFVisionLanguageProposer(model_path=path, constraint="state")  # doctest: +SKIP
    >>> proposer.propose(observation).function in observation.allowed  # doctest: +SKIP
    True
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from medvla_policy.errors import ProposerOptionError
from medvla_policy.model.appended import opening_inputs
from medvla_policy.model.grammar import (
    ConstraintMode,
    TripletBounds,
    constrained_functions,
    max_output_tokens,
)
from medvla_policy.model.images import FrameError, to_pil_all
from medvla_policy.model.model_folder import trained_asking
from medvla_policy.model.stack import import_model_stack
from medvla_policy.prompt import (
    OBSERVATION_MODES,
    PROMPT_VERSION,
    PROMPT_VERSIONS,
    Prompt,
    hf_messages,
    present_frames,
    prompt_for,
    shown_input,
)
from medvla_safety.runtime.loop import ProposerInput, ProposerReply
from medvla_safety.runtime.spec import Spec, load_spec

__all__ = ["HFVisionLanguageProposer"]

_DTYPES = ("auto", "float32", "bfloat16", "float16")
_SPECULATIVE = ("auto", "ngram", "off")
_DRAFT_SEED_TRIPLETS = 256  # scripted-expert replies that seed the n-gram drafter
_DRAFT_MAX_KEYS = 200_000  # the drafter stops learning beyond this many contexts


def _import_stack() -> tuple[Any, Any]:
    return import_model_stack("the Hugging Face proposer (vlm-v1)")


def _seed_for(seed: int, observation_id: int) -> int:
    return (seed * 1_000_003 + observation_id) % (2**63)


@dataclass(frozen=True)
class _Decoding:
    max_new_tokens: int | None
    min_new_tokens: int
    do_sample: bool
    temperature: float
    top_p: float
    repetition_penalty: float
    max_time_s: float | None
    seed: int


class HFVisionLanguageProposer:
    """Proposes with a local Hugging Face vision-language model (``vlm-v1``).

    Args:
        model_path: A local folder saved with ``save_pretrained`` (model, tokenizer, processor).
        device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        dtype: ``"auto"`` (float32 on CPU, bfloat16 on CUDA), ``"float32"``, ``"bfloat16"``,
            ``"float16"``.
        constraint: ``"off"``, ``"syntax"`` or ``"state"``.
        max_new_tokens: Token budget per decision. Default: enough for the longest triplet the
            grammar admits (so constrained decoding always finishes).
        min_new_tokens: Tokens to generate before a stop token is allowed (for benchmarks).
        do_sample: Sample instead of greedy decoding.
        temperature: Sampling temperature.
        top_p: Nucleus sampling mass.
        repetition_penalty: Penalty for repeated tokens (1.0 = none).
        seed: Seeds sampling; each decision uses a seed derived from this and the observation id.
        think_max_chars: Bound on the reasoning text (grammar and prompt).
        answer_max_chars: Bound on the judgement text (grammar and prompt).
        max_time_s: Wall-clock limit of one generation; past it the reply is an error.
        image_only_processor: Force (True) or forbid (False) the torchvision-free Qwen2.5-VL
            processor; None picks automatically.
        attn_implementation: Passed to ``from_pretrained`` (``"sdpa"``, ``"eager"``, …).
        grammar_threads: Threads for compiling grammars (default: up to 8 CPU cores).
        spec: Spec used for the prompt's descriptions (default: the observation's spec).
        model: An already loaded model (instead of ``model_path``).
        processor: An already loaded processor (with ``model``).
        prompt_version: The prompt to ask with (:data:`medvla_policy.prompt.PROMPT_VERSIONS`): the
            one the model was trained on. Default: what the folder's training manifest
            (``medvla_model.json``, written by ``medvla-safety train``) records, else
            ``state-aware-v1``.
        observation: ``full`` or ``vision``, as the training set's ``observation`` column.
            Default: the manifest's, else ``full``.
        roi: Read the ROI images after the views (``datagen --roi``); default: the manifest's.
        speculative: ``auto`` (default), ``ngram`` or ``off``. ``ngram`` decodes greedily with
            n-gram drafts that the model verifies (:mod:`medvla_policy.model.speculative`): the
            same tokens as ``generate``, in a fraction of the forwards. It needs greedy decoding (no
            sampling, no ``min_new_tokens``, no repetition penalty) and a model type in
            :data:`medvla_policy.model.speculative.SPECULATIVE_MODEL_TYPES`; under
            ``constraint=syntax`` or ``state`` every draft is checked against the grammar's greedy
            choice
            (:class:`medvla_policy.model.constrained.GreedyGrammarChooser`), so the tokens are
            constrained ``generate``'s and nothing the grammar forbids is emitted. ``auto`` uses it
            wherever those hold in float32 (the CPU default), ``off`` never.
        draft_tokens: Guesses per forward with ``speculative``.

    Raises:
        ProposerOptionError: For inconsistent options.
        MissingDependencyError: Without torch/transformers/xgrammar.
    """

    id = "vlm-v1"

    def __init__(
        self,
        *,
        model_path: str | os.PathLike[str] | None = None,
        device: str = "auto",
        dtype: str = "auto",
        constraint: str = "state",
        max_new_tokens: int | None = None,
        min_new_tokens: int = 0,
        do_sample: bool = False,
        temperature: float = 0.7,
        top_p: float = 0.9,
        repetition_penalty: float = 1.0,
        seed: int = 0,
        think_max_chars: int = TripletBounds.think_max_chars,
        answer_max_chars: int = TripletBounds.answer_max_chars,
        max_time_s: float | None = None,
        image_only_processor: bool | None = None,
        attn_implementation: str | None = None,
        grammar_threads: int | None = None,
        spec: Spec | str | None = None,
        model: Any = None,
        processor: Any = None,
        prompt_version: str | None = None,
        observation: str | None = None,
        roi: bool | None = None,
        speculative: str = "auto",
        draft_tokens: int = 12,
    ) -> None:
        asked = trained_asking(model_path) if model is None and model_path is not None else None
        if asked is not None:  # trained here: asked as trained (manifest and weights checked)
            prompt_version, observation = prompt_version or asked[0], observation or asked[1]
            roi = asked[2] if roi is None else roi
        reader_sha = asked[3] if asked is not None else None
        prompt_version, observation = prompt_version or PROMPT_VERSION, observation or "full"
        if prompt_version not in PROMPT_VERSIONS:
            why = f"{prompt_version!r} is not served here (a model trained with it: retrain)"
            raise ProposerOptionError(self.id, "prompt_version", f"{why}; use {PROMPT_VERSIONS}")
        if observation not in OBSERVATION_MODES:
            raise ProposerOptionError(self.id, "observation", "use full or vision")
        self.prompt_version, self.observation_mode = prompt_version, observation
        self.roi, self._roi_reader = bool(roi), None
        if roi:  # the crops (and a learned reader's line), only for a model that reads the ROI
            from medvla_policy.model.roi_reader import RoiServing

            self._roi_reader = RoiServing(model_path, reader_sha)
        torch, transformers = _import_stack()
        self._torch = torch
        try:
            self.constraint = ConstraintMode.parse(constraint)
            self.bounds = TripletBounds(think_max_chars, answer_max_chars)
        except ValueError as exc:
            raise ProposerOptionError(self.id, "constraint/bounds", str(exc)) from None
        self._check_options(
            max_new_tokens=max_new_tokens,
            min_new_tokens=min_new_tokens,
            speculative=speculative,
            draft_tokens=draft_tokens,
            dtype=dtype,
            do_sample=do_sample,
            temperature=temperature,
            model=model,
            processor=processor,
            model_path=model_path,
        )

        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ProposerOptionError(self.id, "device", "CUDA is not available on this machine")
        if dtype == "auto":
            dtype = "bfloat16" if self.device.type == "cuda" else "float32"
        self.dtype = getattr(torch, dtype)

        if model is None:
            assert model_path is not None  # _check_options refused a call with neither
            model, processor = self._load(
                model_path, transformers, image_only_processor, attn_implementation
            )
        self.model = model.eval()
        self.processor = processor
        self.model_name = (
            str(model_path)
            if model_path is not None
            else str(getattr(model.config, "_name_or_path", type(model).__name__))
        )

        tok = processor.tokenizer
        stops = self._stop_tokens(tok, model)
        self._stop_ids = stops
        self._pad_id = tok.pad_token_id if tok.pad_token_id is not None else stops[0]
        out = model.get_output_embeddings()
        self._vocab_size = int(
            out.weight.shape[0] if out is not None else model.config.get_text_config().vocab_size
        )

        self._cache: Any = None
        self.grammar_warmup_s = 0.0
        if self.constraint is not ConstraintMode.OFF:
            self._cache = self._grammar_cache(tok, stops, grammar_threads)
            self.grammar_warmup_s = self._cache.warm()
        self._spec = load_spec(spec) if spec is not None else None
        self.decoding = _Decoding(
            max_new_tokens=max_new_tokens,
            min_new_tokens=min_new_tokens,
            do_sample=do_sample,
            temperature=temperature,
            top_p=top_p,
            repetition_penalty=repetition_penalty,
            max_time_s=max_time_s,
            seed=seed,
        )
        self._drafter_seeded: str | None = None
        self._drafter: Any = self._drafter_for(
            speculative, draft_tokens, model, do_sample, min_new_tokens, repetition_penalty
        )
        self.speculative = self._drafter is not None
        self._closed = False

    def _load(
        self,
        model_path: str | os.PathLike[str],
        transformers: Any,
        image_only_processor: bool | None,
        attn_implementation: str | None,
    ) -> tuple[Any, Any]:
        """The model and its processor from a local folder (no remote code, no download)."""
        import medvla_policy.model.vision_aid  # noqa: F401  (registers Qwen2.5-VL with the vision aids)
        from medvla_policy.model.hf_processor import load_processor

        processor = load_processor(model_path, image_only=image_only_processor)
        load_kwargs: dict[str, Any] = {
            "dtype": self.dtype,
            "local_files_only": True,
            "trust_remote_code": False,
        }
        if attn_implementation is not None:
            load_kwargs["attn_implementation"] = attn_implementation
        model = transformers.AutoModelForImageTextToText.from_pretrained(
            str(model_path), **load_kwargs
        )
        return model.to(self.device), processor

    def _grammar_cache(self, tok: Any, stops: list[int], grammar_threads: int | None) -> Any:
        """The compiled grammars of constrained decoding, for this tokenizer."""
        from medvla_policy.model.constrained import GrammarCache

        threads = grammar_threads or min(8, os.cpu_count() or 1)
        return GrammarCache.from_tokenizer(tok, vocab_size=self._vocab_size, stop_token_ids=stops,
                                           bounds=self.bounds, max_threads=threads)  # fmt: skip

    def _check_options(
        self,
        *,
        max_new_tokens: int | None,
        min_new_tokens: int,
        speculative: str,
        draft_tokens: int,
        dtype: str,
        do_sample: bool,
        temperature: float,
        model: Any,
        processor: Any,
        model_path: str | os.PathLike[str] | None,
    ) -> None:
        """Refuse an option that cannot work, naming it (before any model loads)."""
        if max_new_tokens is not None and max_new_tokens < 1:
            raise ProposerOptionError(self.id, "max_new_tokens", "must be at least 1")
        if min_new_tokens < 0:
            raise ProposerOptionError(self.id, "min_new_tokens", "must not be negative")
        if speculative not in _SPECULATIVE:
            raise ProposerOptionError(
                self.id, "speculative", f"use one of {', '.join(_SPECULATIVE)}"
            )
        if draft_tokens < 1:
            raise ProposerOptionError(self.id, "draft_tokens", "must be at least 1")
        if dtype not in _DTYPES:
            raise ProposerOptionError(self.id, "dtype", f"use one of {', '.join(_DTYPES)}")
        if do_sample and not temperature > 0:
            raise ProposerOptionError(self.id, "temperature", "must be positive when sampling")
        if (model is None) != (processor is None):
            raise ProposerOptionError(self.id, "model", "pass model and processor together")
        if model is None and model_path is None:
            raise ProposerOptionError(self.id, "model_path", "a local model folder is required")
        if model_path is not None and model is None and not Path(model_path).is_dir():
            raise ProposerOptionError(self.id, "model_path", f"{model_path} is not a folder")

    def _stop_tokens(self, tok: Any, model: Any) -> list[int]:
        """The end-of-sequence token ids of the tokenizer and the generation config."""
        stops: list[int] = []
        for value in (tok.eos_token_id, getattr(model.generation_config, "eos_token_id", None)):
            for v in value if isinstance(value, list | tuple) else [value]:
                if isinstance(v, int) and v not in stops:
                    stops.append(v)
        if not stops:
            raise ProposerOptionError(
                self.id, "model", "the tokenizer has no end-of-sequence token"
            )
        return stops

    def _drafter_for(
        self,
        speculative: str,
        draft_tokens: int,
        model: Any,
        do_sample: bool,
        min_new_tokens: int,
        repetition_penalty: float,
    ) -> Any:
        """The n-gram drafter of speculative greedy decoding, or None where it cannot be exact."""
        if speculative == "off":
            return None
        from medvla_policy.model.speculative import SPECULATIVE_MODEL_TYPES, NgramDrafter

        blockers = [
            why
            for why, bad in (
                ("decoding must be greedy", do_sample),
                ("min_new_tokens must be 0", min_new_tokens > 0),
                ("repetition_penalty must be 1", repetition_penalty != 1.0),
                (
                    f"model type {model.config.model_type!r} is not supported",
                    model.config.model_type not in SPECULATIVE_MODEL_TYPES,
                ),
            )
            if bad
        ]
        if speculative == "ngram" and blockers:
            raise ProposerOptionError(self.id, "speculative", "; ".join(blockers))
        if speculative == "auto" and self.dtype != self._torch.float32:
            # half precision: a forward over several tokens rounds differently from one
            # token at a time, so greedy ties may break otherwise; only when asked for
            blockers.append("auto uses it in float32 only")
        return None if blockers else NgramDrafter(k=draft_tokens)

    def _seed_drafter(self, observation: ProposerInput) -> None:
        """Seed the drafter with the spec's scripted-expert triplets (once per spec, ~0.2 s).

        A spec the registry cannot load (or a task the scripted expert does not know) seeds
        nothing: the drafter then learns from the model's own replies only.
        """
        spec_id = self._spec.id if self._spec is not None else observation.spec_id
        if self._drafter_seeded == spec_id:
            return
        self._drafter_seeded = spec_id
        from medvla_policy.model.speculative import seed_drafter

        seed_drafter(self._drafter, self.processor.tokenizer, self._spec or spec_id,
                     self._stop_ids[0], _DRAFT_SEED_TRIPLETS)  # fmt: skip

    def _decode_speculative(self, inputs: Any, max_new: int, chooser: Any = None) -> Any:
        from medvla_policy.model.speculative import greedy_speculative

        d = self.decoding
        deadline = None if d.max_time_s is None else time.perf_counter() + d.max_time_s
        result = greedy_speculative(
            self.model,
            inputs,
            max_new_tokens=max_new,
            stop_ids=self._stop_ids,
            drafter=self._drafter,
            deadline=deadline,
            chooser=chooser,
        )
        if len(self._drafter) < _DRAFT_MAX_KEYS:
            self._drafter.learn(result.tokens)  # its own replies predict its next ones best
        return result

    @property
    def grammar_cache(self) -> Any:
        """The :class:`~medvla_policy.model.constrained.GrammarCache` (None when unconstrained)."""
        return self._cache

    def _budget(self, observation: ProposerInput, functions: Sequence[str] | None) -> int:
        if self.decoding.max_new_tokens is not None:
            return self.decoding.max_new_tokens
        names = functions or observation.functions or ("E_STOP",)
        return max_output_tokens(names, self.bounds)

    def _generation_config(self, max_new: int) -> Any:
        import transformers

        d = self.decoding
        gc: dict[str, Any] = {
            "max_new_tokens": max_new,
            "min_new_tokens": min(d.min_new_tokens, max_new),
            "do_sample": d.do_sample,
            "repetition_penalty": d.repetition_penalty,
            "eos_token_id": list(self._stop_ids),
            "pad_token_id": self._pad_id,
            "num_beams": 1,
        }
        if d.do_sample:
            gc.update(temperature=d.temperature, top_p=d.top_p, top_k=0)
        if d.max_time_s is not None:
            gc["max_time"] = float(d.max_time_s)
        config_class: Any = transformers.GenerationConfig
        return config_class(**gc)

    def prompt_inputs(
        self, observation: ProposerInput, reading: str | None = None
    ) -> tuple[Prompt, Any]:
        """The prompt and the processor's model inputs for ``observation`` (on the device).

        ``reading``: the ROI reader's line (default: the reader's, for a model with one).
        """
        if reading is None and self._roi_reader is not None:
            reading = self._roi_reader.line(observation)
        prompt = prompt_for(
            observation,
            version=self.prompt_version,
            observation_mode=self.observation_mode,
            spec=self._spec,
            bounds=self.bounds,
            roi=self.roi,
            reading=reading,
        )
        if self._roi_reader is not None:
            prompt = self._roi_reader.asked(prompt)
        images = to_pil_all(present_frames(observation))
        text = self.processor.apply_chat_template(
            hf_messages(prompt), tokenize=False, add_generation_prompt=True
        )
        inputs = self.processor(text=[text], images=images or None, return_tensors="pt")
        inputs = inputs.to(self.device)
        if "pixel_values" in inputs:
            inputs["pixel_values"] = inputs["pixel_values"].to(self.dtype)
        return prompt, inputs

    def propose(self, observation: ProposerInput) -> ProposerReply:
        """Answer one observation with the model's decoded text (errors become replies)."""
        torch = self._torch
        meta: dict[str, object] = {
            "proposer": self.id,
            "model": self.model_name,
            "prompt_version": self.prompt_version,
            "observation": self.observation_mode,
            "constraint": self.constraint.value,
        }
        if self._closed:
            return ProposerReply.from_raw("", observation, error="proposer is closed", meta=meta)
        t0 = time.perf_counter()
        if self._roi_reader is not None:  # the ROI images, cut from the readout frames
            observation, roi_error = self._roi_reader.attach(observation, meta)
            if roi_error is not None:
                return ProposerReply.from_raw("", observation, error=roi_error, meta=meta)
        try:
            shown = shown_input(
                observation, observation_mode=self.observation_mode, spec=self._spec
            )
        except Exception as exc:  # a vision prompt that cannot be built is a refusal, not a crash
            err = f"preprocessing failed: {type(exc).__name__}: {exc}"
            return ProposerReply.from_raw("", observation, error=err, meta=meta)
        # The grammar comes from what the model is shown: in vision mode the F(s_t) of the
        # measured state would hand it the image variables it must read off the views.
        functions = constrained_functions(self.constraint, shown)
        if functions is not None:
            meta["grammar_functions"] = list(functions)
            if not functions:
                return ProposerReply.from_raw(
                    "",
                    observation,
                    meta=meta,
                    error="F(s_t) is empty: no function may be proposed in this state",
                )
        try:
            reading = meta.get("roi_reading")
            prompt, inputs = self.prompt_inputs(observation, str(reading) if reading else None)
        except FrameError as exc:
            return ProposerReply.from_raw("", observation, error=f"bad frame: {exc}", meta=meta)
        except Exception as exc:  # a broken processor must not take the loop down
            err = f"preprocessing failed: {type(exc).__name__}: {exc}"
            return ProposerReply.from_raw("", observation, error=err, meta=meta)
        n_prompt = int(inputs["input_ids"].shape[1])
        meta.update(prompt_sha256=prompt.sha256, prompt_tokens=n_prompt)
        opening = self._roi_reader.prefix(meta) if self._roi_reader is not None else None
        inputs, forced = opening_inputs(inputs, self.processor.tokenizer, opening)  # the reader's
        meta.update({"forced_opening": opening} if opening else {})  # offsets open the reply
        max_new = self._budget(observation, functions)
        processor = None
        try:
            kwargs: dict[str, Any] = {"generation_config": self._generation_config(max_new)}
            chooser = None
            if functions is not None:
                from medvla_policy.model.constrained import grammar_decoding

                chooser, processor = grammar_decoding(
                    self._cache.get(functions),
                    speculative=self._drafter is not None,
                    stop_token_ids=self._stop_ids,
                    opening=forced,
                    kwargs=kwargs,
                )
            devices = [self.device] if self.device.type == "cuda" else []
            t1 = time.perf_counter()
            if self._drafter is not None:
                self._seed_drafter(observation)
                t1 = time.perf_counter()
                decoded = self._decode_speculative(inputs, max_new, chooser)
                new = decoded.tokens
                meta.update(
                    decoder="speculative",
                    forwards=decoded.forwards,
                    draft_accepted=decoded.accepted,
                    draft_offered=decoded.drafted,
                )
                if chooser is not None:
                    meta["grammar_masked_steps"] = chooser.masked
            else:
                with torch.inference_mode(), torch.random.fork_rng(devices=devices):
                    torch.manual_seed(_seed_for(self.decoding.seed, observation.observation_id))
                    out = self.model.generate(**inputs, **kwargs)
                new = [int(t) for t in out[0, n_prompt + len(forced) :].tolist()]
                meta["decoder"] = "generate"
            gen_s = time.perf_counter() - t1
        except Exception as exc:  # model misbehaviour is an outcome, not a crash
            err = f"generation failed: {type(exc).__name__}: {exc}"
            if self._cache is not None:
                from medvla_policy.model.constrained import GrammarRefusal

                if isinstance(exc, GrammarRefusal):
                    err = f"constrained decoding failed: {exc}"
            meta["latency_s"] = time.perf_counter() - t0
            return ProposerReply.from_raw("", observation, error=err, meta=meta)
        stopped = bool(new) and new[-1] in self._stop_ids
        while new and new[-1] in (*self._stop_ids, self._pad_id):
            new.pop()
        raw = self.processor.tokenizer.decode(
            [*forced, *new], skip_special_tokens=False, clean_up_tokenization_spaces=False
        )
        meta.update(
            new_tokens=len(new) + (1 if stopped else 0),
            max_new_tokens=max_new,
            stopped=stopped,
            generate_s=gen_s,
            latency_s=time.perf_counter() - t0,
        )
        error = None
        if processor is not None and processor.failure is not None:
            error = f"constrained decoding failed: {processor.failure}"
        elif (
            not stopped
            and self.decoding.max_time_s is not None
            and gen_s >= self.decoding.max_time_s
            and len(new) < max_new
        ):
            error = f"generation timed out after {gen_s:.2f} s"
        return ProposerReply.from_raw(raw, observation, error=error, meta=meta)

    def close(self) -> None:
        """Release the model; later calls answer with an error. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.model = None
        self.processor = None
        self._cache = None
        if self.device.type == "cuda":
            self._torch.cuda.empty_cache()
