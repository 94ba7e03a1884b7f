// The loop's periodic traffic over an ns-3 network (cpsmc network).
//
// Every period T the sensor (on the plant's node) sends one datagram of `sc_bytes` to
// the controller, and `phase_c` of a period later the controller sends one datagram of
// `ca_bytes` back to the actuator (on the plant's node), from step -warmup to
// steps - 1. Each datagram carries its step in its first 8 bytes. The program writes
// a line `origin T0` (the simulation time of step 0's sending, ns), then one line per
// datagram: link, step, send, first transmission and receive time in simulation
// nanoseconds (-1 when it never arrived or was never transmitted), frame bytes on the
// first hop (-1 where the device does not report it) and datagram bytes.
//
// The configuration is a file of `key value` lines written and validated by
// cpsmc.realloop.ns3.spec; every key the kind needs must be there (no defaults here, so
// that one place, the Python spec, documents them).
//
// Usage: loop_traffic CONFIG OUTPUT

#include "ns3/applications-module.h"
#include "ns3/core-module.h"
#include "ns3/csma-module.h"
#include "ns3/internet-module.h"
#include "ns3/lr-wpan-module.h"
#include "ns3/lte-module.h"
#include "ns3/mobility-module.h"
#include "ns3/network-module.h"
#include "ns3/point-to-point-module.h"
#include "ns3/propagation-module.h"
#include "ns3/sixlowpan-module.h"
#include "ns3/traffic-control-module.h"
#include "ns3/wifi-module.h"

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <set>
#include <fstream>
#include <sstream>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

using namespace ns3;

namespace
{

const uint16_t SC_PORT = 9001;   // sensor -> controller
const uint16_t CA_PORT = 9002;   // controller -> actuator
const uint16_t CROSS_PORT = 9100; // cross and background traffic (discarded)

std::map<std::string, std::string> g_config;

// every key the program reads: a line with any other key is refused
const std::set<std::string> kKeys = {
    "background_bytes",
    "background_pps",
    "ca_bytes",
    "core_delay_ns",
    "cross_bytes",
    "cross_kind",
    "cross_load",
    "cross_off_s",
    "cross_on_s",
    "data_mode",
    "delay_ns",
    "distance_m",
    "drain_ns",
    "kind",
    "loss_exponent",
    "loss_model",
    "max_backoffs",
    "max_be",
    "max_frame_retries",
    "max_range_m",
    "min_be",
    "nodes",
    "period_ns",
    "phase_c_ns",
    "queue_packets",
    "rate_bps",
    "rate_manager",
    "sc_bytes",
    "seed",
    "settle_ns",
    "standard",
    "stations",
    "steps",
    "warmup_steps",
};

std::string
Text(const std::string& key)
{
    auto it = g_config.find(key);
    if (it == g_config.end())
    {
        throw std::runtime_error("configuration has no key " + key);
    }
    return it->second;
}

double
Number(const std::string& key)
{
    return std::stod(Text(key));
}

int64_t
Integer(const std::string& key)
{
    return std::stoll(Text(key));
}

// One record per datagram of the loop; index = step + warmup.
struct Record
{
    int64_t send = -1;
    int64_t tx = -1;
    int64_t recv = -1;
    int64_t frame = -1;
};

std::vector<Record> g_records[2]; // 0: sc, 1: ca
int64_t g_warmup = 0;
std::map<uint64_t, std::pair<int, int64_t>> g_uid; // packet uid -> (link, index)

int64_t
StepOf(Ptr<const Packet> packet)
{
    uint8_t head[8];
    packet->CopyData(head, 8);
    int64_t step = 0;
    std::memcpy(&step, head, 8);
    return step;
}

void
Receive(int link, Ptr<Socket> socket)
{
    Ptr<Packet> packet;
    Address from;
    while ((packet = socket->RecvFrom(from)))
    {
        if (packet->GetSize() < 8)
        {
            continue;
        }
        int64_t index = StepOf(packet) + g_warmup;
        if (index < 0 || index >= static_cast<int64_t>(g_records[link].size()))
        {
            continue;
        }
        Record& record = g_records[link][index];
        if (record.recv < 0) // a duplicate (a MAC retransmission seen twice) keeps the first
        {
            record.recv = Simulator::Now().GetNanoSeconds();
        }
    }
}

void
SendLoop(int link, Ptr<Socket> socket, int64_t step, uint32_t bytes)
{
    std::vector<uint8_t> body(bytes, 0);
    std::memcpy(body.data(), &step, 8);
    Ptr<Packet> packet = Create<Packet>(body.data(), bytes);
    Record& record = g_records[link][step + g_warmup];
    record.send = Simulator::Now().GetNanoSeconds();
    g_uid[packet->GetUid()] = {link, step + g_warmup};
    socket->Send(packet);
}

// The first transmission of a loop datagram on its first hop (point-to-point, CSMA).
void
TxBegin(Ptr<const Packet> packet)
{
    auto it = g_uid.find(packet->GetUid());
    if (it == g_uid.end())
    {
        return;
    }
    Record& record = g_records[it->second.first][it->second.second];
    if (record.tx < 0)
    {
        record.tx = Simulator::Now().GetNanoSeconds();
        record.frame = packet->GetSize();
    }
}

// Poisson cross traffic: exponential gaps of mean bytes * 8 / bps.
struct PoissonFlow
{
    Ptr<Socket> socket;
    Ptr<ExponentialRandomVariable> gap;
    uint32_t bytes;
    Time stop;
};

void
PoissonSend(std::shared_ptr<PoissonFlow> flow)
{
    if (Simulator::Now() >= flow->stop)
    {
        return;
    }
    flow->socket->Send(Create<Packet>(flow->bytes));
    Simulator::Schedule(Seconds(flow->gap->GetValue()), &PoissonSend, flow);
}

Ptr<Socket>
UdpSender(Ptr<Node> node, const Address& remote)
{
    Ptr<Socket> socket = Socket::CreateSocket(node, UdpSocketFactory::GetTypeId());
    if (InetSocketAddress::IsMatchingType(remote))
    {
        socket->Bind();
    }
    else
    {
        socket->Bind6();
    }
    socket->Connect(remote);
    return socket;
}

void
Discard(Ptr<Socket> socket)
{
    Address from;
    while (socket->RecvFrom(from))
    {
    }
}

void
Sink(Ptr<Node> node, bool ipv6)
{
    Ptr<Socket> socket = Socket::CreateSocket(node, UdpSocketFactory::GetTypeId());
    if (ipv6)
    {
        socket->Bind(Inet6SocketAddress(Ipv6Address::GetAny(), CROSS_PORT));
    }
    else
    {
        socket->Bind(InetSocketAddress(Ipv4Address::GetAny(), CROSS_PORT));
    }
    socket->SetRecvCallback(MakeCallback(&Discard));
}

// A flow of mean rate `bps` from `node` to `remote`: Poisson or on/off (exponential on
// and off times, the peak rate chosen so that the mean is `bps`).
void
CrossFlow(Ptr<Node> node, const Address& remote, double bps, uint32_t bytes, Time start, Time stop)
{
    if (bps <= 0)
    {
        return;
    }
    std::string kind = Text("cross_kind");
    if (kind == "poisson")
    {
        auto flow = std::make_shared<PoissonFlow>();
        flow->socket = UdpSender(node, remote);
        flow->gap = CreateObject<ExponentialRandomVariable>();
        flow->gap->SetAttribute("Mean", DoubleValue(bytes * 8.0 / bps));
        flow->bytes = bytes;
        flow->stop = stop;
        Simulator::Schedule(start + Seconds(flow->gap->GetValue()), &PoissonSend, flow);
        return;
    }
    double on = Number("cross_on_s");
    double off = Number("cross_off_s");
    OnOffHelper helper("ns3::UdpSocketFactory", remote);
    helper.SetAttribute("DataRate", DataRateValue(DataRate(static_cast<uint64_t>(bps * (on + off) / on))));
    helper.SetAttribute("PacketSize", UintegerValue(bytes));
    helper.SetAttribute("OnTime", StringValue("ns3::ExponentialRandomVariable[Mean=" + std::to_string(on) + "]"));
    helper.SetAttribute("OffTime",
                        StringValue("ns3::ExponentialRandomVariable[Mean=" + std::to_string(off) + "]"));
    ApplicationContainer apps = helper.Install(node);
    apps.Start(start);
    apps.Stop(stop);
}

void
Place(Ptr<Node> node, double x, double y)
{
    Ptr<ConstantPositionMobilityModel> mobility = node->GetObject<ConstantPositionMobilityModel>();
    if (!mobility)
    {
        mobility = CreateObject<ConstantPositionMobilityModel>();
        node->AggregateObject(mobility);
    }
    mobility->SetPosition(Vector(x, y, 0.0));
}

// Contending nodes on a circle of the given radius around the origin.
void
PlaceOnCircle(NodeContainer nodes, double radius, uint32_t first)
{
    for (uint32_t i = first; i < nodes.GetN(); ++i)
    {
        double angle = 2.0 * M_PI * (i - first + 1) / (nodes.GetN() - first + 1);
        Place(nodes.Get(i), radius * std::cos(angle), radius * std::sin(angle));
    }
}

struct Topology
{
    Ptr<Node> plant;
    Ptr<Node> controller;
    Address controller_sc; // where the sensor sends
    Address plant_ca;      // where the controller sends
    bool ipv6 = false;
};

Address
Remote(const Topology& topology, Ipv4Address v4, Ipv6Address v6, uint16_t port)
{
    if (topology.ipv6)
    {
        return Inet6SocketAddress(v6, port);
    }
    return InetSocketAddress(v4, port);
}

std::string
QueueSize()
{
    return std::to_string(Integer("queue_packets")) + "p";
}

// IPv4 on a wired network (node 0 the plant, node 1 the controller) whose only buffer is
// the devices' drop-tail queue: the queue disc that address assignment installs is removed.
Topology
Wired(NodeContainer nodes, NetDeviceContainer devices, Ipv4InterfaceContainer& interfaces)
{
    InternetStackHelper().Install(nodes);
    Ipv4AddressHelper addresses("10.1.1.0", "255.255.255.0");
    interfaces = addresses.Assign(devices);
    TrafficControlHelper().Uninstall(devices);
    Topology topology{nodes.Get(0), nodes.Get(1)};
    topology.controller_sc = InetSocketAddress(interfaces.GetAddress(1), SC_PORT);
    topology.plant_ca = InetSocketAddress(interfaces.GetAddress(0), CA_PORT);
    return topology;
}

Topology
PointToPoint(Time start, Time stop)
{
    NodeContainer nodes(2);
    PointToPointHelper link;
    link.SetDeviceAttribute("DataRate", DataRateValue(DataRate(static_cast<uint64_t>(Number("rate_bps")))));
    link.SetChannelAttribute("Delay", TimeValue(NanoSeconds(Integer("delay_ns"))));
    link.SetQueue("ns3::DropTailQueue<Packet>", "MaxSize", QueueSizeValue(QueueSize()));
    NetDeviceContainer devices = link.Install(nodes);
    Ipv4InterfaceContainer interfaces;
    Topology topology = Wired(nodes, devices, interfaces);
    double cross = Number("cross_load") * Number("rate_bps");
    uint32_t bytes = Integer("cross_bytes");
    for (int side = 0; side < 2; ++side)
    {
        Sink(nodes.Get(side), false);
        CrossFlow(nodes.Get(side), InetSocketAddress(interfaces.GetAddress(1 - side), CROSS_PORT), cross, bytes,
                  start, stop);
    }
    Config::ConnectWithoutContext("/NodeList/*/DeviceList/*/$ns3::PointToPointNetDevice/PhyTxBegin",
                                  MakeCallback(&TxBegin));
    return topology;
}

Topology
Csma(Time start, Time stop)
{
    uint32_t count = Integer("nodes");
    NodeContainer nodes(count);
    CsmaHelper bus;
    bus.SetChannelAttribute("DataRate", DataRateValue(DataRate(static_cast<uint64_t>(Number("rate_bps")))));
    bus.SetChannelAttribute("Delay", TimeValue(NanoSeconds(Integer("delay_ns"))));
    bus.SetQueue("ns3::DropTailQueue<Packet>", "MaxSize", QueueSizeValue(QueueSize()));
    NetDeviceContainer devices = bus.Install(nodes);
    Ipv4InterfaceContainer interfaces;
    Topology topology = Wired(nodes, devices, interfaces);
    NeighborCacheHelper().PopulateNeighborCache(); // no ARP exchange in the loop's timing
    double cross = Number("cross_load") * Number("rate_bps");
    uint32_t bytes = Integer("cross_bytes");
    for (uint32_t i = 0; i < count; ++i)
    {
        Sink(nodes.Get(i), false);
    }
    if (count == 2) // the two loop nodes also carry the cross traffic, as on a point-to-point link
    {
        for (int side = 0; side < 2; ++side)
        {
            CrossFlow(nodes.Get(side), InetSocketAddress(interfaces.GetAddress(1 - side), CROSS_PORT),
                      cross / 2, bytes, start, stop);
        }
    }
    for (uint32_t i = 2; i < count; ++i) // the other nodes share the load, each to the next one
    {
        uint32_t peer = i + 1 < count ? i + 1 : (count > 3 ? 2 : 1);
        CrossFlow(nodes.Get(i), InetSocketAddress(interfaces.GetAddress(peer), CROSS_PORT), cross / (count - 2),
                  bytes, start, stop);
    }
    Config::ConnectWithoutContext("/NodeList/*/DeviceList/*/$ns3::CsmaNetDevice/PhyTxBegin",
                                  MakeCallback(&TxBegin));
    return topology;
}

void
AddLossModel(YansWifiChannelHelper& channel)
{
    std::string model = Text("loss_model");
    if (model == "log-distance")
    {
        channel.AddPropagationLoss("ns3::LogDistancePropagationLossModel", "Exponent",
                                   DoubleValue(Number("loss_exponent")));
    }
    else if (model == "friis")
    {
        channel.AddPropagationLoss("ns3::FriisPropagationLossModel");
    }
    else // "range": every frame within max_range_m arrives, none beyond
    {
        channel.AddPropagationLoss("ns3::RangePropagationLossModel", "MaxRange", DoubleValue(Number("max_range_m")));
    }
}

Topology
Wifi(Time start, Time stop)
{
    uint32_t stations = Integer("stations");
    Ptr<Node> ap = CreateObject<Node>(); // the controller's node is the access point
    NodeContainer stas(1 + stations);    // 0: the plant, then the contending stations
    Place(ap, 0.0, 0.0);
    double distance = Number("distance_m");
    Place(stas.Get(0), distance, 0.0);
    PlaceOnCircle(stas, distance, 1);

    std::string standard = Text("standard");
    WifiHelper wifi;
    wifi.SetStandard(standard == "a" ? WIFI_STANDARD_80211a
                                     : (standard == "n" ? WIFI_STANDARD_80211n : WIFI_STANDARD_80211ac));
    std::string manager = Text("rate_manager");
    if (manager == "constant")
    {
        wifi.SetRemoteStationManager("ns3::ConstantRateWifiManager", "DataMode", StringValue(Text("data_mode")),
                                     "ControlMode", StringValue(Text("data_mode")));
    }
    else if (manager == "minstrel")
    {
        wifi.SetRemoteStationManager(standard == "a" ? "ns3::MinstrelWifiManager" : "ns3::MinstrelHtWifiManager");
    }
    else
    {
        wifi.SetRemoteStationManager("ns3::IdealWifiManager");
    }
    YansWifiChannelHelper channel;
    channel.SetPropagationDelay("ns3::ConstantSpeedPropagationDelayModel");
    AddLossModel(channel);
    YansWifiPhyHelper phy;
    phy.SetChannel(channel.Create());
    if (standard == "n")
    {
        phy.Set("ChannelSettings", StringValue("{36, 20, BAND_5GHZ, 0}"));
    }
    WifiMacHelper mac;
    Ssid ssid("cpsmc");
    mac.SetType("ns3::StaWifiMac", "Ssid", SsidValue(ssid));
    NetDeviceContainer staDevices = wifi.Install(phy, mac, stas);
    mac.SetType("ns3::ApWifiMac", "Ssid", SsidValue(ssid));
    NetDeviceContainer apDevice = wifi.Install(phy, mac, ap);
    wifi.AssignStreams(staDevices, 100);
    wifi.AssignStreams(apDevice, 200);

    NodeContainer all(ap);
    all.Add(stas);
    InternetStackHelper().Install(all);
    Ipv4AddressHelper addresses("10.1.1.0", "255.255.255.0");
    Ipv4InterfaceContainer apInterface = addresses.Assign(apDevice);
    Ipv4InterfaceContainer staInterfaces = addresses.Assign(staDevices);
    NeighborCacheHelper().PopulateNeighborCache();
    Topology topology{stas.Get(0), ap};
    topology.controller_sc = InetSocketAddress(apInterface.GetAddress(0), SC_PORT);
    topology.plant_ca = InetSocketAddress(staInterfaces.GetAddress(0), CA_PORT);
    Sink(ap, false);
    double bps = Number("background_pps") * Integer("background_bytes") * 8.0;
    for (uint32_t i = 1; i <= stations; ++i) // uplink background traffic to the access point
    {
        CrossFlow(stas.Get(i), InetSocketAddress(apInterface.GetAddress(0), CROSS_PORT), bps,
                  Integer("background_bytes"), start, stop);
    }
    return topology;
}

// Neighbor discovery of every 6LoWPAN address in advance, as NeighborCacheHelper does for
// the other kinds (it does not reach 6LoWPAN devices): no solicitation in the loop's timing.
void
FillNeighborCaches(NodeContainer nodes, NetDeviceContainer devices, Ipv6InterfaceContainer interfaces)
{
    for (uint32_t i = 0; i < nodes.GetN(); ++i)
    {
        Ptr<Ipv6L3Protocol> ipv6 = nodes.Get(i)->GetObject<Ipv6L3Protocol>();
        Ptr<Ipv6Interface> own = ipv6->GetInterface(ipv6->GetInterfaceForDevice(devices.Get(i)));
        for (uint32_t j = 0; j < nodes.GetN(); ++j)
        {
            if (j == i)
            {
                continue;
            }
            for (uint32_t a = 0; a < 2; ++a) // link-local and global
            {
                NdiscCache::Entry* entry = own->GetNdiscCache()->Add(interfaces.GetAddress(j, a));
                entry->SetMacAddress(devices.Get(j)->GetAddress());
                entry->MarkAutoGenerated();
            }
        }
    }
}

Topology
LrWpan(Time start, Time stop)
{
    uint32_t count = Integer("nodes");
    NodeContainer nodes(count); // 0: the plant, 1: the controller (the PAN coordinator)
    double distance = Number("distance_m");
    Place(nodes.Get(1), 0.0, 0.0);
    Place(nodes.Get(0), distance, 0.0);
    for (uint32_t i = 2; i < count; ++i)
    {
        double angle = 2.0 * M_PI * (i - 1) / (count - 1);
        Place(nodes.Get(i), distance * std::cos(angle), distance * std::sin(angle));
    }
    static LrWpanHelper lrWpan; // its destructor disposes of the channel: it must outlive the run
    NetDeviceContainer radios = lrWpan.Install(nodes);
    NetDeviceContainer coordinatorFirst;
    coordinatorFirst.Add(radios.Get(1));
    coordinatorFirst.Add(radios.Get(0));
    for (uint32_t i = 2; i < count; ++i)
    {
        coordinatorFirst.Add(radios.Get(i));
    }
    lrWpan.CreateAssociatedPan(coordinatorFirst, 1);
    for (uint32_t i = 0; i < count; ++i)
    {
        Ptr<lrwpan::LrWpanNetDevice> radio = DynamicCast<lrwpan::LrWpanNetDevice>(radios.Get(i));
        Ptr<lrwpan::LrWpanCsmaCa> csma = radio->GetCsmaCa();
        csma->SetMacMinBE(Integer("min_be"));
        csma->SetMacMaxBE(Integer("max_be"));
        csma->SetMacMaxCSMABackoffs(Integer("max_backoffs"));
        radio->GetMac()->SetMacMaxFrameRetries(Integer("max_frame_retries"));
        lrWpan.AddMobility(radio->GetPhy(), nodes.Get(i)->GetObject<MobilityModel>());
    }
    lrWpan.AssignStreams(radios, 100);
    InternetStackHelper internet;
    internet.SetIpv4StackInstall(false);
    internet.Install(nodes);
    SixLowPanHelper sixLowPan;
    NetDeviceContainer devices = sixLowPan.Install(radios);
    Ipv6AddressHelper addresses;
    addresses.SetBase(Ipv6Address("2001:1::"), Ipv6Prefix(64));
    Ipv6InterfaceContainer interfaces = addresses.Assign(devices);
    FillNeighborCaches(nodes, devices, interfaces);
    Topology topology{nodes.Get(0), nodes.Get(1)};
    topology.ipv6 = true;
    topology.controller_sc = Inet6SocketAddress(interfaces.GetAddress(1, 1), SC_PORT);
    topology.plant_ca = Inet6SocketAddress(interfaces.GetAddress(0, 1), CA_PORT);
    Sink(nodes.Get(1), true);
    double bps = Number("background_pps") * Integer("background_bytes") * 8.0;
    for (uint32_t i = 2; i < count; ++i) // the other nodes report to the coordinator
    {
        CrossFlow(nodes.Get(i), Inet6SocketAddress(interfaces.GetAddress(1, 1), CROSS_PORT), bps,
                  Integer("background_bytes"), start, stop);
    }
    return topology;
}

Topology
Lte(Time start, Time stop)
{
    // the helpers dispose of the core network's nodes when they go: they must outlive the run
    static Ptr<LteHelper> lte = CreateObject<LteHelper>();
    static Ptr<PointToPointEpcHelper> epc = CreateObject<PointToPointEpcHelper>();
    lte->SetEpcHelper(epc);
    Ptr<Node> pgw = epc->GetPgwNode();
    Ptr<Node> controller = CreateObject<Node>(); // a host behind the core network
    InternetStackHelper internet;
    internet.Install(controller);
    PointToPointHelper backhaul;
    backhaul.SetDeviceAttribute("DataRate", DataRateValue(DataRate("10Gb/s")));
    backhaul.SetChannelAttribute("Delay", TimeValue(NanoSeconds(Integer("core_delay_ns"))));
    NetDeviceContainer core = backhaul.Install(pgw, controller);
    Ipv4AddressHelper addresses("1.0.0.0", "255.0.0.0");
    Ipv4InterfaceContainer coreInterfaces = addresses.Assign(core);
    Ipv4StaticRoutingHelper routing;
    routing.GetStaticRouting(controller->GetObject<Ipv4>())
        ->AddNetworkRouteTo(Ipv4Address("7.0.0.0"), Ipv4Mask("255.0.0.0"), 1);

    uint32_t ues = 1 + Integer("stations");
    NodeContainer enb(1);
    NodeContainer ue(ues); // 0: the plant, then the other users
    Place(enb.Get(0), 0.0, 0.0);
    double distance = Number("distance_m");
    Place(ue.Get(0), distance, 0.0);
    PlaceOnCircle(ue, distance, 1);
    NetDeviceContainer enbDevice = lte->InstallEnbDevice(enb);
    NetDeviceContainer ueDevices = lte->InstallUeDevice(ue);
    internet.Install(ue);
    Ipv4InterfaceContainer ueInterfaces = epc->AssignUeIpv4Address(ueDevices);
    for (uint32_t i = 0; i < ues; ++i)
    {
        routing.GetStaticRouting(ue.Get(i)->GetObject<Ipv4>())
            ->SetDefaultRoute(epc->GetUeDefaultGatewayAddress(), 1);
    }
    lte->Attach(ueDevices, enbDevice.Get(0));
    lte->AssignStreams(ueDevices, 100);
    lte->AssignStreams(enbDevice, 200);
    Topology topology{ue.Get(0), controller};
    topology.controller_sc = InetSocketAddress(coreInterfaces.GetAddress(1), SC_PORT);
    topology.plant_ca = InetSocketAddress(ueInterfaces.GetAddress(0), CA_PORT);
    Sink(controller, false);
    double bps = Number("background_pps") * Integer("background_bytes") * 8.0;
    for (uint32_t i = 1; i < ues; ++i)
    {
        CrossFlow(ue.Get(i), InetSocketAddress(coreInterfaces.GetAddress(1), CROSS_PORT), bps,
                  Integer("background_bytes"), start, stop);
    }
    return topology;
}

} // namespace

int
main(int argc, char* argv[])
{
    if (argc != 3)
    {
        std::fprintf(stderr, "usage: loop_traffic CONFIG OUTPUT\n");
        return 2;
    }
    try
    {
        std::ifstream config(argv[1]);
        std::string line;
        while (std::getline(config, line))
        {
            // one `key value` pair a line, each key once: anything else is not what cpsmc wrote
            std::istringstream words(line);
            std::string key;
            std::string value;
            std::string extra;
            if (!(words >> key >> value) || (words >> extra))
            {
                throw std::runtime_error("configuration line is not `key value`: " + line);
            }
            if (kKeys.count(key) == 0)
            {
                throw std::runtime_error("configuration has an unknown key " + key);
            }
            if (!g_config.emplace(key, value).second)
            {
                throw std::runtime_error("configuration repeats the key " + key);
            }
        }
        RngSeedManager::SetSeed(1);
        RngSeedManager::SetRun(static_cast<uint64_t>(Integer("seed")) + 1);

        int64_t period = Integer("period_ns");
        int64_t steps = Integer("steps");
        g_warmup = Integer("warmup_steps");
        int64_t phase = Integer("phase_c_ns");
        // step -warmup starts after the network has settled (Wi-Fi association, LTE attach)
        Time origin = NanoSeconds(Integer("settle_ns") + g_warmup * period);
        Time last = origin + NanoSeconds(steps * period);
        Time stop = last + NanoSeconds(Integer("drain_ns"));
        for (auto& records : g_records)
        {
            records.assign(steps + g_warmup, Record{});
        }

        std::string kind = Text("kind");
        Topology topology;
        Time crossStart = NanoSeconds(Integer("settle_ns") / 2);
        if (kind == "p2p")
        {
            topology = PointToPoint(crossStart, last);
        }
        else if (kind == "csma")
        {
            topology = Csma(crossStart, last);
        }
        else if (kind == "wifi")
        {
            topology = Wifi(crossStart, last);
        }
        else if (kind == "lrwpan")
        {
            topology = LrWpan(crossStart, last);
        }
        else if (kind == "lte")
        {
            topology = Lte(crossStart, last);
        }
        else
        {
            throw std::runtime_error("unknown kind " + kind);
        }

        // the loop's sockets: the sensor and the actuator on the plant's node
        Ptr<Socket> sensor = UdpSender(topology.plant, topology.controller_sc);
        Ptr<Socket> controllerIn = Socket::CreateSocket(topology.controller, UdpSocketFactory::GetTypeId());
        Ptr<Socket> actuatorIn = Socket::CreateSocket(topology.plant, UdpSocketFactory::GetTypeId());
        if (topology.ipv6)
        {
            controllerIn->Bind(Inet6SocketAddress(Ipv6Address::GetAny(), SC_PORT));
            actuatorIn->Bind(Inet6SocketAddress(Ipv6Address::GetAny(), CA_PORT));
        }
        else
        {
            controllerIn->Bind(InetSocketAddress(Ipv4Address::GetAny(), SC_PORT));
            actuatorIn->Bind(InetSocketAddress(Ipv4Address::GetAny(), CA_PORT));
        }
        controllerIn->SetRecvCallback(MakeBoundCallback(&Receive, 0));
        actuatorIn->SetRecvCallback(MakeBoundCallback(&Receive, 1));
        Ptr<Socket> controllerOut = UdpSender(topology.controller, topology.plant_ca);
        uint32_t scBytes = Integer("sc_bytes");
        uint32_t caBytes = Integer("ca_bytes");
        for (int64_t k = -g_warmup; k < steps; ++k)
        {
            Time at = origin + NanoSeconds(k * period);
            Simulator::Schedule(at, &SendLoop, 0, sensor, k, scBytes);
            Simulator::Schedule(at + NanoSeconds(phase), &SendLoop, 1, controllerOut, k, caBytes);
        }
        Simulator::Stop(stop);
        Simulator::Run();
        Simulator::Destroy();

        std::FILE* out = std::fopen(argv[2], "w");
        if (!out)
        {
            throw std::runtime_error(std::string("cannot write ") + argv[2]);
        }
        const uint32_t bytes[2] = {scBytes, caBytes};
        std::fprintf(out, "origin %lld\n", static_cast<long long>(origin.GetNanoSeconds()));
        for (int link = 0; link < 2; ++link)
        {
            for (size_t i = 0; i < g_records[link].size(); ++i)
            {
                const Record& r = g_records[link][i];
                std::fprintf(out, "%d %lld %lld %lld %lld %lld %u\n", link,
                             static_cast<long long>(static_cast<int64_t>(i) - g_warmup),
                             static_cast<long long>(r.send), static_cast<long long>(r.tx),
                             static_cast<long long>(r.recv), static_cast<long long>(r.frame), bytes[link]);
            }
        }
        std::fclose(out);
    }
    catch (const std::exception& error)
    {
        std::fprintf(stderr, "loop_traffic: %s\n", error.what());
        return 1;
    }
    return 0;
}
