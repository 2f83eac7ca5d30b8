// The C ABI of fiberlab_c.h over the header-only models (docs/cpp.md "C ABI").
#include "fiberlab_c.h"

#include <chrono>
#include <cstring>
#include <map>
#include <type_traits>
#include <memory>
#include <random>
#include <sstream>

#include "fiberlab/fiberlab.hpp"

namespace {

using namespace fiberlab;

struct Base {
    virtual ~Base() = default;
    virtual int dims() const = 0;
    virtual void eval(const double* wi, const double* wo, double* S) const = 0;
    virtual double pdf(const double* wi, const double* wo) const = 0;
    virtual void sample(const double* wi, const double* u, double* wo, double* weight, double* pdf) const = 0;
    virtual double info(const std::string& key) const = 0;
};

template <typename Model, typename Float> struct Wrap final : Base {
    Model m;
    template <typename... A> explicit Wrap(A&&... a) : m(std::forward<A>(a)...) {}
    static Vec3<Float> v(const double* w) { return {Float(w[0]), Float(w[1]), Float(w[2])}; }
    int dims() const override { return Model::SampleDimensions; }
    void eval(const double* wi, const double* wo, double* S) const override {
        auto s = m.eval(v(wi), v(wo));
        for (int c = 0; c < 3; ++c) S[c] = double(s[c]);
    }
    double pdf(const double* wi, const double* wo) const override { return double(m.pdf(v(wi), v(wo))); }
    void sample(const double* wi, const double* u, double* wo, double* weight, double* pdf) const override {
        Float uf[8];
        for (int i = 0; i < Model::SampleDimensions; ++i) uf[i] = Float(u[i]);
        auto s = m.sample(v(wi), uf);
        wo[0] = double(s.wo.x); wo[1] = double(s.wo.y); wo[2] = double(s.wo.z);
        for (int c = 0; c < 3; ++c) weight[c] = double(s.weight[c]);
        *pdf = double(s.pdf);
    }
    double info(const std::string& key) const override {
        if constexpr (std::is_same_v<Model, Chiang2016<Float>>) {
            if (key == "n_nodes") return m.n_nodes();
            if (key == "beta_m") return m.beta_m();
            if (key == "beta_n") return m.beta_n();
        } else {
            if (key == "max_order") return m.max_order();
            if (key == "table_cells") return double(m.table().cells());
        }
        throw Error("unknown info key " + key);
    }
};

using Options = std::map<std::string, std::string>;

Options parse(const char* options) {
    Options out;
    std::stringstream ss(options ? options : "");
    std::string item;
    while (std::getline(ss, item, ',')) {
        if (item.find_first_not_of(' ') == std::string::npos) continue;
        auto eq = item.find('=');
        if (eq == std::string::npos) throw Error("option '" + item + "' must read key=value");
        std::string key = item.substr(0, eq);
        key.erase(0, key.find_first_not_of(' '));
        key.erase(key.find_last_not_of(' ') + 1);
        out[key] = item.substr(eq + 1);
    }
    return out;
}

double take(Options& o, const char* key, double dflt) {
    auto it = o.find(key);
    if (it == o.end()) return dflt;
    const std::string val = it->second;
    o.erase(it);
    char* end = nullptr;
    double x = std::strtod(val.c_str(), &end);
    if (end == val.c_str() || !std::isfinite(x)) throw Error(std::string("option ") + key + " must be a number");
    return x;
}

int take_int(Options& o, const char* key, int dflt) {
    double x = take(o, key, dflt);
    if (x != std::floor(x) || std::abs(x) > 1e9) throw Error(std::string(key) + " must be an integer");
    return int(x);
}

template <typename Float> std::unique_ptr<Base> make(const std::string& name, const Material& mat, Options o) {
    std::unique_ptr<Base> out;
    if (name == "chiang2016") {
        Chiang2016Options co;
        co.beta_m = take(o, "beta_m", 0);
        co.beta_n = take(o, "beta_n", 0);
        co.n_nodes = take_int(o, "n_nodes", 0);
        if (!o.empty()) throw Error("chiang2016 has no option " + o.begin()->first);
        out = std::make_unique<Wrap<Chiang2016<Float>, Float>>(mat, co);
    } else if (name == "deon2011" || name == "nonsep") {
        ProductOptions po;
        po.n_nodes = take_int(o, "n_nodes", 70);
        po.max_order = take_int(o, "max_order", 0);
        if (!o.empty()) throw Error(name + " has no option " + o.begin()->first);
        if (name == "deon2011") out = std::make_unique<Wrap<DEon2011<Float>, Float>>(mat, po);
        else out = std::make_unique<Wrap<NonSep<Float>, Float>>(mat, po);
    } else if (name == "fiberlab2026") {
        auto it = o.find("table");
        if (it == o.end()) throw Error("fiberlab2026 needs table=<file written by fiberlab.cpp.export_tables>");
        std::string path = it->second;
        o.erase(it);
        if (!o.empty()) throw Error(name + " has no option " + o.begin()->first);
        out = std::make_unique<Wrap<FiberLab2026<Float>, Float>>(mat, path);
    } else {
        throw Error("unknown model '" + name + "' (chiang2016, deon2011, nonsep, fiberlab2026)");
    }
    return out;
}

std::unique_ptr<Base> create(const char* model, double eta, double beta, double alpha, const double* mu_a,
                             const char* options, int single) {
    if (!model || !mu_a) throw Error("model and mu_a must be given");
    Material mat;
    mat.eta = eta; mat.beta = beta; mat.alpha = alpha;
    mat.mu_a = {mu_a[0], mu_a[1], mu_a[2]};
    auto o = parse(options);
    return single ? make<float>(model, mat, o) : make<double>(model, mat, o);
}

void message(char* err, int len, const char* what) {
    if (err && len > 0) {
        std::strncpy(err, what, size_t(len) - 1);
        err[len - 1] = 0;
    }
}

/// body()'s status, or the status of the exception it threw with its message copied into err: the
/// entry points that report a message (no C++ exception crosses the ABI)
template <typename Body> int reporting(char* err, int err_len, Body&& body) {
    try {
        return body();
    } catch (const fiberlab::Error& e) {
        message(err, err_len, e.what());
        return FL_BAD_ARGUMENT;
    } catch (const std::exception& e) {
        message(err, err_len, e.what());
        return FL_INTERNAL;
    }
}

}  // namespace

struct fl_model {
    std::unique_ptr<Base> impl;
};

#define FL_GUARD(...)                                    \
    try {                                                \
        __VA_ARGS__                                      \
    } catch (const fiberlab::Error&) {                   \
        return FL_BAD_ARGUMENT;                          \
    } catch (...) {                                      \
        return FL_INTERNAL;                              \
    }

extern "C" {

int fl_create(const char* model, double eta, double beta, double alpha, const double* mu_a, const char* options,
              int single, fl_model** out, char* err, int err_len) {
    if (!out) return FL_BAD_ARGUMENT;
    *out = nullptr;
    return reporting(err, err_len, [&] {
        auto m = std::make_unique<fl_model>();
        m->impl = create(model, eta, beta, alpha, mu_a, options, single);
        *out = m.release();
        return int(FL_OK);
    });
}

void fl_destroy(fl_model* m) { delete m; }

int fl_sample_dimensions(const fl_model* m) { return m ? m->impl->dims() : FL_BAD_ARGUMENT; }

int fl_info(const fl_model* m, const char* key, double* value) {
    if (!m || !key || !value) return FL_BAD_ARGUMENT;
    FL_GUARD(*value = m->impl->info(key); return FL_OK;)
}

int fl_eval(const fl_model* m, long n, const double* wi, const double* wo, double* S) {
    if (!m || n < 0 || (n && (!wi || !wo || !S))) return FL_BAD_ARGUMENT;
    FL_GUARD(for (long i = 0; i < n; ++i) m->impl->eval(wi + 3 * i, wo + 3 * i, S + 3 * i); return FL_OK;)
}

int fl_pdf(const fl_model* m, long n, const double* wi, const double* wo, double* pdf) {
    if (!m || n < 0 || (n && (!wi || !wo || !pdf))) return FL_BAD_ARGUMENT;
    FL_GUARD(for (long i = 0; i < n; ++i) pdf[i] = m->impl->pdf(wi + 3 * i, wo + 3 * i); return FL_OK;)
}

int fl_sample(const fl_model* m, long n, const double* wi, const double* u, double* wo, double* weight, double* pdf) {
    if (!m || n < 0 || (n && (!wi || !u || !wo || !weight || !pdf))) return FL_BAD_ARGUMENT;
    int d = m->impl->dims();
    FL_GUARD(for (long i = 0; i < n; ++i) m->impl->sample(wi + 3 * i, u + d * i, wo + 3 * i, weight + 3 * i, pdf + i);
             return FL_OK;)
}

int fl_time(const fl_model* m, int what, long n, unsigned seed, double* seconds, double* checksum) {
    if (!m || n <= 0 || !seconds || !checksum || (what != 0 && what != 1)) return FL_BAD_ARGUMENT;
    FL_GUARD(
        std::mt19937_64 rng(seed);
        std::uniform_real_distribution<double> U(0.0, 1.0);
        int d = m->impl->dims();
        std::vector<double> wi(3 * size_t(n)), wo(3 * size_t(n)), u(size_t(d) * n), out(3), pd(1);
        for (long i = 0; i < n; ++i) {   // directions uniform on the sphere
            for (int s = 0; s < 2; ++s) {
                double z = 2 * U(rng) - 1, a = 2 * fiberlab::Pi * U(rng), r = std::sqrt(1 - z * z);
                double* w = (s ? wo.data() : wi.data()) + 3 * i;
                w[0] = z; w[1] = r * std::cos(a); w[2] = r * std::sin(a);
            }
            for (int k = 0; k < d; ++k) u[size_t(d) * i + k] = std::min(U(rng), 1.0 - 1e-7);
        }
        double sum = 0, wdir[3];
        auto t0 = std::chrono::steady_clock::now();
        for (long i = 0; i < n; ++i) {
            if (what == 0) {
                m->impl->eval(&wi[3 * i], &wo[3 * i], out.data());
                sum += out[0] + out[1] + out[2];
            } else {
                m->impl->sample(&wi[3 * i], &u[size_t(d) * i], wdir, out.data(), pd.data());
                sum += out[0] + pd[0];
            }
        }
        auto t1 = std::chrono::steady_clock::now();
        *seconds = std::chrono::duration<double>(t1 - t0).count();
        *checksum = sum;
        return FL_OK;)
}

int fl_time_build(const char* model, double eta, double beta, double alpha, const double* mu_a, const char* options,
                  int single, int repeats, double* seconds, char* err, int err_len) {
    if (!seconds || repeats < 1) return FL_BAD_ARGUMENT;
    return reporting(err, err_len, [&] {
        std::vector<double> t;
        for (int r = 0; r < repeats; ++r) {
            auto t0 = std::chrono::steady_clock::now();
            auto m = create(model, eta, beta, alpha, mu_a, options, single);
            t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
        }
        std::sort(t.begin(), t.end());
        *seconds = t[t.size() / 2];
        return int(FL_OK);
    });
}

}  // extern "C"
