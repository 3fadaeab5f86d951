// Closed-loop test harness: runs a generated controller against the plant and writes CSV.
//
// Mirrors codegen/closed_loop.py operation for operation (plant RK4 with substeps and
// zero-order hold, sample k at t = k * dt, reference angles unwrapped along time), so the C
// closed loop can be compared with the Python reference bit for bit on the same machine.
//
//   nmpc_harness CONFIG     CONFIG: lines "key values...", keys below
//   nmpc_harness --info     dimensions and workspace size
//
// Keys: mode closed_loop|batch|replay|timing, dt, steps, substeps, x0, plant_params, disturbance,
//       params, weights (controller overrides), output (CSV path), trace (replay input),
//       repeat (timing: closed loops to run; the output gets one line per update, in ns),
//       solution 1 (closed loop: append the whole input sequence U of every sample),
//       calls (residual_timing: residual evaluations to time, spread over the samples),
//       offsets FILE (rows: added to the true state before the controller sees it),
//       reinit_at K... (samples at which init is called instead of update),
//       split 1 (the split update: prepare from the previous sample, then feedback; the
//       timing is the feedback's),
//       seed, ops (fuzz: operations of the seeded random driver of fuzz_driver.hpp);
//       mode batch: batch FILE (many closed loops, one per line: start, plant, disturbance,
//       noise, sensor events; see parse_loop), output gets one line of metrics per loop,
//       trajectories DIR (optional: every loop's samples as DIR/ID.csv, the closed_loop CSV);
//       mode gmres_check: the generated GMRES against Eigen on the solver's Newton systems
//       (only in the target nmpc_gmres_check, the one that needs Eigen: parsing and
//       instantiating Eigen was two thirds of the harness's compile time).
#ifdef NMPC_GMRES_CHECK
#include <Eigen/Dense>
#endif

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <cstdint>
#include <map>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "fuzz_driver.hpp"
#include "harness_adapter.hpp"

namespace {

using adapter::NREF;
using adapter::NU;
using adapter::NX;
// The plant state. The RK4 step below combines these entry by entry in the order an Eigen
// expression (and the Python reference's NumPy) evaluates them, so results agree to the bit.
struct StateVec {
    std::array<double, NX> v{};
    double *data() { return v.data(); }
    const double *data() const { return v.data(); }
    double &operator[](int i) { return v[i]; }
    double operator[](int i) const { return v[i]; }
};
// Every reported error: the tracking errors, then the output errors (the campaign's columns).
constexpr int NERROR = adapter::NTRACK + adapter::NOUTPUT;
constexpr int NTRACK_SLOTS = NERROR > 0 ? NERROR : 1;

struct Config {
    std::map<std::string, std::vector<std::string>> values;

    explicit Config(const std::string &path) {
        std::ifstream in(path);
        if (!in) throw std::runtime_error("cannot read config " + path);
        std::string line;
        while (std::getline(in, line)) {
            std::istringstream words(line);
            std::string key, word;
            if (!(words >> key) || key[0] == '#') continue;
            std::vector<std::string> &list = values[key];
            while (words >> word) list.push_back(word);
        }
    }
    bool has(const std::string &key) const { return values.count(key) > 0; }
    std::string text(const std::string &key) const {
        auto it = values.find(key);
        if (it == values.end() || it->second.empty())
            throw std::runtime_error("config: missing " + key);
        return it->second[0];
    }
    double number(const std::string &key) const { return std::stod(text(key)); }
    std::vector<double> numbers(const std::string &key, std::size_t expected) const {
        std::vector<double> out;
        auto it = values.find(key);
        if (it == values.end()) throw std::runtime_error("config: missing " + key);
        for (const std::string &w : it->second) out.push_back(std::stod(w));
        if (out.size() != expected)
            throw std::runtime_error("config: " + key + " needs " + std::to_string(expected) +
                                     " values, got " + std::to_string(out.size()));
        return out;
    }
};

// The scenario reference at given times, angles unwrapped along successive calls
// (codegen.closed_loop.ReferenceSignal).
class ReferenceSignal {
  public:
    void operator()(const double *times, int count, double *P, double *Pdot) {
        for (int i = 0; i < count; ++i) adapter::scenario_reference(times[i], P + i * NREF, Pdot + i * NREF);
        if (!anchor_valid_) {
            for (int j = 0; j < NREF; ++j) anchor_[j] = P[j];
            anchor_valid_ = true;
        }
        for (int a = 0; a < adapter::NANGLE; ++a) {
            const int j = adapter::ANGLES[a];
            double prev = anchor_[j];
            for (int i = 0; i < count; ++i) {
                const int k = i * NREF + j;
                P[k] = unwrap(P[k], prev);
                prev = P[k];
            }
            anchor_[j] = P[j];
        }
    }

  private:
    static double unwrap(double raw, double previous) {
        const double two_pi = 6.283185307179586, pi = 3.141592653589793;
        double d = raw - previous;
        d = d - two_pi * std::floor((d + pi) / two_pi);
        return previous + d;
    }
    double anchor_[NREF > 0 ? NREF : 1] = {};
    bool anchor_valid_ = false;
};

class Plant {
  public:
    Plant(std::vector<double> params, std::vector<double> disturbance, double dt, int substeps)
        : params_(std::move(params)), dist_(std::move(disturbance)), h_(dt / substeps),
          substeps_(substeps) {}

    StateVec step(StateVec x, const double *u) const {
        const double h = h_;
        const double half = 0.5 * h, sixth = h / 6.0;
        for (int s = 0; s < substeps_; ++s) {
            const StateVec k1 = f(x, u);
            const StateVec k2 = f(axpy(x, half, k1), u);
            const StateVec k3 = f(axpy(x, half, k2), u);
            const StateVec k4 = f(axpy(x, h, k3), u);
            for (int i = 0; i < NX; ++i)
                x[i] = x[i] + sixth * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i]);
        }
        return x;
    }

  private:
    static StateVec axpy(const StateVec &x, double a, const StateVec &k) {  // x + a k
        StateVec out;
        for (int i = 0; i < NX; ++i) out[i] = x[i] + a * k[i];
        return out;
    }
    StateVec f(const StateVec &x, const double *u) const {
        StateVec xdot;
        adapter::plant(x.data(), u, params_.data(), dist_.data(), xdot.data());
        return xdot;
    }
    std::vector<double> params_, dist_;
    double h_;
    int substeps_;
};

void write_row(FILE *out, const std::vector<double> &row) {
    for (std::size_t i = 0; i < row.size(); ++i)
        std::fprintf(out, i ? ",%.17g" : "%.17g", row[i]);
    std::fputc('\n', out);
}

void configure(adapter::Controller &ctl, const Config &cfg) {
    ctl.setup();
    if (cfg.has("params")) {
        const std::vector<double> p = cfg.numbers("params", adapter::NPARAM);
        for (int i = 0; i < adapter::NPARAM; ++i)
            if (!adapter::parameter_held(i) && ctl.set_parameter(i, p[i]) != 0)
                throw std::runtime_error("params: refused");
    }
    if (cfg.has("weights")) {
        const std::vector<double> w = cfg.numbers("weights", adapter::NWEIGHT);
        for (int i = 0; i < adapter::NWEIGHT; ++i)
            if (ctl.set_weight(i, w[i]) != 0) throw std::runtime_error("weights: refused");
    }
}

// Runtime-reference mode: give the controller its reference at its stage times.
void supply_reference(adapter::Controller &ctl, ReferenceSignal &supply, double t) {
    if (!adapter::RUNTIME_REFERENCE) return;
    double times[adapter::N + 1], P[(adapter::N + 1) * NREF], Pdot[(adapter::N + 1) * NREF];
    ctl.stage_times(t, times);
    supply(times, adapter::N + 1, P, Pdot);
    ctl.set_reference(P, Pdot);
}

// What varies between the closed loops of a batch: start, plant, disturbance, what the
// controller sees on top of the true state, re-initializations.
struct LoopSpec {
    std::vector<double> x0, plant_params, disturbance;
    std::vector<double> offsets;  // (steps + 1) * NX, or empty: exact measurements
    std::vector<int> reinit;
};

LoopSpec loop_from_config(const Config &cfg) {
    LoopSpec spec;
    spec.x0 = cfg.numbers("x0", NX);
    spec.plant_params = cfg.numbers("plant_params", adapter::NPARAM);
    spec.disturbance = cfg.numbers("disturbance", adapter::NDIST);
    const int steps = static_cast<int>(cfg.number("steps"));
    if (cfg.has("offsets")) {
        std::ifstream in(cfg.text("offsets"));
        std::string word;  // strtod: nan and inf are valid offsets (fault injection)
        while (in >> word) spec.offsets.push_back(std::strtod(word.c_str(), nullptr));
        if (spec.offsets.size() != static_cast<std::size_t>((steps + 1) * NX))
            throw std::runtime_error("offsets: need (steps + 1) * nx values");
    }
    if (cfg.has("reinit_at"))
        for (const std::string &w : cfg.values.at("reinit_at")) spec.reinit.push_back(std::stoi(w));
    return spec;
}

// One closed loop: sample k at t = k * dt, the plant stepped between samples with the input
// held; on_sample(k, t, x, u, status, ns) sees every sample (ns: wall time of the call).
template <class OnSample>
void run_loop(const Config &cfg, const LoopSpec &spec, adapter::Controller &ctl,
              OnSample on_sample) {
    const double dt = cfg.number("dt");
    const int steps = static_cast<int>(cfg.number("steps"));
    Plant plant(spec.plant_params, spec.disturbance, dt, static_cast<int>(cfg.number("substeps")));
    configure(ctl, cfg);
    ReferenceSignal supply;
    StateVec x;
    std::copy(spec.x0.begin(), spec.x0.begin() + NX, x.v.begin());
    const bool split = cfg.has("split") && cfg.number("split") != 0.0;
    if (split && !adapter::Controller::SPLIT)
        throw std::runtime_error("split: the controller has no split update (solver option "
                                 "split_update)");
    double u[NU];
    StateVec previous;  // split: the previous sample's measurement (its input is u)
    for (int k = 0; k <= steps; ++k) {
        const double t = static_cast<double>(k) * dt;
        if (k > 0) x = plant.step(x, u);
        StateVec measured = x;
        if (!spec.offsets.empty())
            for (int i = 0; i < NX; ++i) measured[i] += spec.offsets[k * NX + i];
        supply_reference(ctl, supply, t);
        const bool init = k == 0 ||
                          std::find(spec.reinit.begin(), spec.reinit.end(), k) != spec.reinit.end();
        // split: the preparation runs before the measurement; the time is the feedback's
        if (split && !init) ctl.prepare(t, previous.data(), u);
        const auto start = std::chrono::steady_clock::now();
        const int status = init    ? ctl.init(t, measured.data(), u)
                           : split ? ctl.feedback(measured.data(), u)
                                   : ctl.update(t, measured.data(), u);
        const auto stop = std::chrono::steady_clock::now();
        previous = measured;
        on_sample(k, t, x, u, status,
                  static_cast<long long>(
                      std::chrono::duration_cast<std::chrono::nanoseconds>(stop - start).count()));
    }
}

template <class OnSample>
void run_loop(const Config &cfg, adapter::Controller &ctl, OnSample on_sample) {
    run_loop(cfg, loop_from_config(cfg), ctl, on_sample);
}

FILE *open_output(const Config &cfg) {
    FILE *out = std::fopen(cfg.text("output").c_str(), "w");
    if (!out) throw std::runtime_error("cannot write " + cfg.text("output"));
    return out;
}

// The closed-loop CSV: t, states, inputs, references (angles unwrapped), status, residual,
// and with `solution` the input sequence U after every sample.
class TrajectoryWriter {
  public:
    TrajectoryWriter(const std::string &path, bool solution) : solution_(solution) {
        out_ = std::fopen(path.c_str(), "w");
        if (!out_) throw std::runtime_error("cannot write " + path);
        std::fputs("t", out_);
        for (const char *name : adapter::STATE_NAMES) std::fprintf(out_, ",%s", name);
        for (const char *name : adapter::INPUT_NAMES) std::fprintf(out_, ",%s", name);
        for (const char *name : adapter::REF_NAMES) std::fprintf(out_, ",ref_%s", name);
        std::fputs(",status,residual", out_);
        if (solution_)
            for (int i = 0; i < adapter::NSOL; ++i) std::fprintf(out_, ",U%d", i);
        std::fputc('\n', out_);
    }
    ~TrajectoryWriter() { std::fclose(out_); }
    TrajectoryWriter(const TrajectoryWriter &) = delete;
    TrajectoryWriter &operator=(const TrajectoryWriter &) = delete;

    void write(adapter::Controller &ctl, double t, const StateVec &x, const double *u,
               const double *ref, int status) {
        std::vector<double> row{t};
        row.insert(row.end(), x.data(), x.data() + NX);
        row.insert(row.end(), u, u + NU);
        row.insert(row.end(), ref, ref + NREF);
        row.push_back(status);
        row.push_back(ctl.residual_norm());
        if (solution_) {
            std::vector<double> U(adapter::NSOL), Udot(adapter::NSOL);
            ctl.get_solution(U.data(), Udot.data());
            row.insert(row.end(), U.begin(), U.end());
        }
        write_row(out_, row);
    }

  private:
    FILE *out_;
    bool solution_;
};

int closed_loop(const Config &cfg) {
    static adapter::Controller ctl;  // static: the workspace may be large for a stack
    ReferenceSignal record;
    TrajectoryWriter out(cfg.text("output"), cfg.has("solution") && cfg.number("solution") != 0.0);
    run_loop(cfg, ctl, [&](int, double t, const StateVec &x, const double *u, int status,
                           long long) {
        double ref[NREF > 0 ? NREF : 1], rate[NREF > 0 ? NREF : 1];
        record(&t, 1, ref, rate);
        out.write(ctl, t, x, u, ref, status);
    });
    return 0;
}

// ---- batch mode: many closed loops per call, one line of metrics each ---------------------

// The measurement noise of the batch mode: splitmix64 and Box-Muller, one normal draw per
// state and sample (codegen/campaign/noise.py is the same generator in Python).
struct SplitMix64 {
    std::uint64_t s;
    std::uint64_t next() {
        std::uint64_t z = (s += 0x9e3779b97f4a7c15ULL);
        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
        return z ^ (z >> 31);
    }
    double uniform() { return std::ldexp(static_cast<double>(next() >> 11), -53); }  // [0, 1)
    double normal() {
        const double u1 = 1.0 - uniform(), u2 = uniform();
        return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
    }
};

// One line of the batch file: id, x0, plant parameters, disturbance, noise std per state,
// noise seed, event count, then per event: first sample, length, kind (0: dropout, every
// state NaN; 1: spike, every state + value), value.
LoopSpec parse_loop(std::istringstream &words, int steps, std::string &id) {
    auto read = [&](const char *what) {
        std::string w;
        if (!(words >> w)) throw std::runtime_error(std::string("batch: missing ") + what);
        return std::strtod(w.c_str(), nullptr);
    };
    LoopSpec spec;
    if (!(words >> id)) throw std::runtime_error("batch: empty line");
    for (int i = 0; i < NX; ++i) spec.x0.push_back(read("x0"));
    for (int i = 0; i < adapter::NPARAM; ++i) spec.plant_params.push_back(read("plant_params"));
    for (int i = 0; i < adapter::NDIST; ++i) spec.disturbance.push_back(read("disturbance"));
    double std_dev[NX];
    bool noisy = false;
    for (double &v : std_dev) {
        v = read("noise std");
        noisy = noisy || v != 0.0;
    }
    std::string seed_word;
    if (!(words >> seed_word)) throw std::runtime_error("batch: missing seed");
    SplitMix64 rng{std::stoull(seed_word)};
    const int events = static_cast<int>(read("event count"));
    if (noisy || events > 0) {
        spec.offsets.assign(static_cast<std::size_t>((steps + 1) * NX), 0.0);
        if (noisy)
            for (int k = 0; k <= steps; ++k)
                for (int i = 0; i < NX; ++i) spec.offsets[k * NX + i] = std_dev[i] * rng.normal();
    }
    for (int e = 0; e < events; ++e) {
        const int first = static_cast<int>(read("event start"));
        const int length = static_cast<int>(read("event length"));
        const int kind = static_cast<int>(read("event kind"));
        const double value = read("event value");
        for (int k = std::max(first, 0); k < std::min(first + length, steps + 1); ++k)
            for (int i = 0; i < NX; ++i) {
                double &o = spec.offsets[k * NX + i];
                o = kind == 0 ? std::nan("") : o + value;
            }
    }
    return spec;
}

// numpy's float modulo (the sign of the divisor), for the angle wrap of codegen.check.metrics.
double py_mod(double a, double b) {
    double r = std::fmod(a, b);
    if (r != 0.0 && ((r < 0.0) != (b < 0.0))) r += b;
    return r;
}

// Closed-loop figures of one loop, accumulated sample by sample.
struct LoopMetrics {
    double sum[NTRACK_SLOTS] = {}, tail_sum[NTRACK_SLOTS] = {};
    long count = 0, tail_count = 0, nonfinite_input = 0;
    bool finite = true;
    double max_violation = 0.0, min_margin = INFINITY, max_residual = 0.0, final_residual = 0.0;
    long status_bits[16] = {};
    long long ns = 0;

    void add(double t, double since, const StateVec &x, const double *u, const double *ref,
             int status, double residual, long long call_ns) {
        const double pi = 3.141592653589793;
        for (int j = 0; j < adapter::NTRACK; ++j) {
            double e = x[adapter::TRACK_STATE[j]] - ref[adapter::TRACK_REF[j]];
            if (adapter::TRACK_ANGLE[j]) e = pi - py_mod(pi - e, 2.0 * pi);
            sum[j] += e * e;
            if (t >= since - 1e-9) tail_sum[j] += e * e;
        }
        double out[adapter::NOUTPUT > 0 ? adapter::NOUTPUT : 1];
        adapter::output_errors(x.data(), ref, out);
        for (int j = 0; j < adapter::NOUTPUT; ++j) {
            sum[adapter::NTRACK + j] += out[j] * out[j];
            if (t >= since - 1e-9) tail_sum[adapter::NTRACK + j] += out[j] * out[j];
        }
        ++count;
        if (t >= since - 1e-9) ++tail_count;
        for (int i = 0; i < NX; ++i) finite = finite && std::isfinite(x[i]);
        for (int j = 0; j < NU; ++j) {
            const double lo = adapter::INPUT_LOWER[j], hi = adapter::INPUT_UPPER[j];
            if (!std::isfinite(u[j])) {
                ++nonfinite_input;
                max_violation = INFINITY;
                min_margin = -INFINITY;
                continue;
            }
            max_violation = std::max({max_violation, lo - u[j], u[j] - hi});
            min_margin = std::min(min_margin, std::min(u[j] - lo, hi - u[j]) / (hi - lo));
        }
        for (int b = 0; b < 16; ++b) status_bits[b] += (status >> b) & 1;
        max_residual = std::isfinite(residual) ? std::max(max_residual, residual) : INFINITY;
        final_residual = residual;
        ns += call_ns;
    }

    static void header(FILE *out) {
        std::fputs("id,finite,nonfinite_input", out);
        for (int j = 0; j < NERROR; ++j) std::fprintf(out, ",mse%d", j);
        for (int j = 0; j < NERROR; ++j) std::fprintf(out, ",mse_tail%d", j);
        std::fputs(",max_input_violation,min_input_margin,max_residual,final_residual", out);
        for (int b = 0; b < 16; ++b) std::fprintf(out, ",bit%d", b);
        std::fputs(",ns\n", out);
    }
    void write(FILE *out, const std::string &id) const {
        std::fprintf(out, "%s,%d,%ld", id.c_str(), finite ? 1 : 0, nonfinite_input);
        for (int j = 0; j < NERROR; ++j) std::fprintf(out, ",%.17g", sum[j] / count);
        for (int j = 0; j < NERROR; ++j)
            std::fprintf(out, ",%.17g", tail_count ? tail_sum[j] / tail_count : 0.0);
        std::fprintf(out, ",%.17g,%.17g,%.17g,%.17g", max_violation, min_margin, max_residual,
                     final_residual);
        for (long n : status_bits) std::fprintf(out, ",%ld", n);
        std::fprintf(out, ",%lld\n", ns);
    }
};

// Mode batch: the closed loops of the file `batch` (one per line, parse_loop) with the
// controller settings of the config; one line of LoopMetrics each in `output`, written as
// each loop ends. With `trajectories DIR`, every loop's samples go to DIR/ID.csv too.
int batch(const Config &cfg) {
    static adapter::Controller ctl;
    std::ifstream in(cfg.text("batch"));
    if (!in) throw std::runtime_error("cannot read batch " + cfg.text("batch"));
    const int steps = static_cast<int>(cfg.number("steps"));
    const double since = 0.75 * steps * cfg.number("dt");
    FILE *out = open_output(cfg);
    LoopMetrics::header(out);
    std::string line;
    while (std::getline(in, line)) {
        std::istringstream words(line);
        std::string id;
        if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
        const LoopSpec spec = parse_loop(words, steps, id);
        std::unique_ptr<TrajectoryWriter> trajectory;
        if (cfg.has("trajectories"))
            trajectory = std::make_unique<TrajectoryWriter>(
                cfg.text("trajectories") + "/" + id + ".csv", false);
        ReferenceSignal record;
        LoopMetrics m;
        run_loop(cfg, spec, ctl, [&](int k, double t, const StateVec &x, const double *u,
                                     int status, long long ns) {
            double ref[NREF > 0 ? NREF : 1], rate[NREF > 0 ? NREF : 1];
            record(&t, 1, ref, rate);
            m.add(t, since, x, u, ref, status, ctl.residual_norm(), k > 0 ? ns : 0);
            if (trajectory) trajectory->write(ctl, t, x, u, ref, status);
        });
        m.write(out, id);
        std::fflush(out);  // a crash later in the batch keeps the loops before it
    }
    std::fclose(out);
    return 0;
}

// Wall time of every update (not init) over `repeat` closed loops, one line each in ns.
int timing(const Config &cfg) {
    static adapter::Controller ctl;
    FILE *out = open_output(cfg);
    const int repeat = static_cast<int>(cfg.number("repeat"));
    for (int rep = 0; rep < repeat; ++rep) {
        run_loop(cfg, ctl, [&](int k, double, const StateVec &, const double *, int,
                               long long ns) {
            if (k > 0) std::fprintf(out, "%lld\n", ns);
        });
    }
    std::fclose(out);
    return 0;
}

// Wall time of the residual evaluation alone, at the points of a closed loop: one line per
// sample, ns per call averaged over a block of calls.
int residual_timing(const Config &cfg) {
    static adapter::Controller ctl;
    FILE *out = open_output(cfg);
    const int steps = static_cast<int>(cfg.number("steps"));
    const int calls = static_cast<int>(cfg.number("calls"));
    const int block = calls / steps > 0 ? calls / steps : 1;
    run_loop(cfg, ctl, [&](int k, double, const StateVec &, const double *, int, long long) {
        if (k > 0) std::fprintf(out, "%lld\n", ctl.time_residual(block));
    });
    std::fclose(out);
    return 0;
}

// The generated GMRES against Eigen on the solver's own Newton systems: at every sample of a
// closed loop, the condensed system of a corrector step at the solver's point (the adapter
// builds it from the generated residual), solved densely (Eigen, full-pivoting LU) and by the
// generated kernel with the full Krylov dimension (must agree to the conditioning) and with
// the solver's own dimension (its residual estimate must be the true residual). One line per
// sample: k, relative error of full GMRES, its estimate and the true residual at K_CHECK,
// ||b||, the condition number estimate of the LU.
#ifdef NMPC_GMRES_CHECK
int gmres_check(const Config &cfg) {
    static adapter::Controller ctl;
    constexpr int n = adapter::NSOL;
    using Matrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    FILE *out = open_output(cfg);
    if (!adapter::Controller::NEWTON) throw std::runtime_error("gmres_check: no GMRES");
    run_loop(cfg, ctl, [&](int k, double, const StateVec &, const double *, int, long long) {
        if (k == 0) return;
        Matrix J(n, n);
        Eigen::VectorXd b(n), y(n), yk(n);
        ctl.newton_system(J.data(), b.data());
        const Eigen::FullPivLU<Matrix> lu(J);
        const Eigen::VectorXd exact = lu.solve(b);
        adapter::generated_gmres(n, J.data(), b.data(), n, y.data());
        const double estimate = adapter::generated_gmres(n, J.data(), b.data(),
                                                         adapter::Controller::K_CHECK,
                                                         yk.data());
        std::fprintf(out, "%d %.17g %.17g %.17g %.17g %.17g\n", k,
                     (y - exact).norm() / exact.norm(), estimate, (J * yk - b).norm(), b.norm(),
                     1.0 / lu.rcond());
    });
    std::fclose(out);
    return 0;
}
#else
int gmres_check(const Config &) {
    throw std::runtime_error("gmres_check: run the target nmpc_gmres_check (built with Eigen)");
}
#endif

// Step-by-step replay: the Python closed loop's measured states, and before each update its
// solver state (U, Udot, ...), so that every step is compared from identical inputs.
int replay(const Config &cfg) {
    const double dt = cfg.number("dt");
    std::ifstream trace(cfg.text("trace"));
    if (!trace) throw std::runtime_error("cannot read trace " + cfg.text("trace"));
    int samples = 0, nstate = 0, nx = 0;
    trace >> samples >> nstate >> nx;
    if (nstate != adapter::NSTATE || nx != NX)
        throw std::runtime_error("trace: dimension mismatch");
    static adapter::Controller ctl;
    configure(ctl, cfg);
    ReferenceSignal supply;
    FILE *out = open_output(cfg);
    std::vector<double> state(nstate), current(nstate);
    double x[NX], u[NU];
    for (int k = 0; k < samples; ++k) {
        double t;
        trace >> t;
        for (double &v : x) trace >> v;
        for (double &v : state) trace >> v;
        if (!trace) throw std::runtime_error("trace: truncated at sample " + std::to_string(k));
        if (t != static_cast<double>(k) * dt) throw std::runtime_error("trace: unexpected time");
        supply_reference(ctl, supply, t);
        int status;
        if (k == 0) {
            status = ctl.init(t, x, u);
        } else {
            status = ctl.update(t, x, u);
        }
        ctl.get_state(current.data());
        std::vector<double> row{static_cast<double>(k), static_cast<double>(status),
                                ctl.residual_norm()};
        row.insert(row.end(), current.begin(), current.end());
        write_row(out, row);
        // The next step starts from the Python solver state of this sample.
        if (ctl.set_state(state.data()) != 0)
            throw std::runtime_error("replay: solution refused at sample " + std::to_string(k));
    }
    std::fclose(out);
    return 0;
}

// The seeded random driver of the API (fuzz_driver.hpp); prints counts, exits 1 on a
// non-finite or out-of-bounds input.
int fuzz_random(const Config &cfg) {
    static adapter::Controller ctl;
    fuzz::RandomSource src{static_cast<uint64_t>(cfg.number("seed"))};
    fuzz::Stats stats;
    const int bad = fuzz::run(ctl, src, static_cast<long>(cfg.number("ops")), stats);
    std::printf("calls %ld updates %ld inits %ld violations %ld status", stats.calls,
                stats.updates, stats.inits, stats.violations);
    for (long n : stats.status_bits) std::printf(" %ld", n);
    std::printf("\n");
    return bad;
}

}  // namespace

int main(int argc, char **argv) {
    try {
        if (argc == 2 && std::string(argv[1]) == "--info") {
            std::printf("nx %d\nnu %d\nnref %d\nn %d\nworkspace_bytes %zu\nreal_bytes %zu\n", NX,
                        NU, NREF, adapter::NSOL, adapter::Controller::workspace_bytes(),
                        adapter::Controller::real_bytes());
            return 0;
        }
        if (argc != 2) {
            std::fprintf(stderr, "usage: %s CONFIG | --info\n", argv[0]);
            return 2;
        }
        const Config cfg(argv[1]);
        const std::string mode = cfg.text("mode");
        if (mode == "closed_loop") return closed_loop(cfg);
        if (mode == "batch") return batch(cfg);
        if (mode == "replay") return replay(cfg);
        if (mode == "timing") return timing(cfg);
        if (mode == "residual_timing") return residual_timing(cfg);
        if (mode == "fuzz") return fuzz_random(cfg);
        if (mode == "gmres_check") return gmres_check(cfg);
        throw std::runtime_error("unknown mode " + mode);
    } catch (const std::exception &e) {
        std::fprintf(stderr, "nmpc_harness: %s\n", e.what());
        return 1;
    }
}
